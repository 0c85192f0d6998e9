import pytest
import yaml

from service import site_files
from service.config import RunConfig
from service.errors import ConfigError

CONFIGS = site_files.CONFIGS


@pytest.mark.parametrize("name", ["injector_9d", "injector_13d", "amis"])
def test_example_configs_validate(name):
    cfg = RunConfig.from_yaml(CONFIGS / f"{name}.yaml")
    assert cfg.name == name and cfg.steps > 0
    assert len(cfg.variables) == {"injector_9d": 9, "injector_13d": 13, "amis": 5}[name]
    assert RunConfig.model_validate(yaml.safe_load(cfg.to_yaml())).model_dump() == cfg.model_dump()  # as stored


def test_example_configs_match_the_models_ranges():
    from models.injector import NINE_D_RANGES, THIRTEEN_D_RANGES

    for name, ranges in (("injector_9d", NINE_D_RANGES), ("injector_13d", THIRTEEN_D_RANGES)):
        cfg = RunConfig.from_yaml(CONFIGS / f"{name}.yaml")
        assert [v.name for v in cfg.variables] == list(ranges)
        for v in cfg.variables:  # 0.1 % of the range inside it, rounded inward: a machine with these limits takes it
            low, high = ranges[v.name]
            margin = 1e-3 * (high - low)
            assert low < v.low <= low + 1.1 * margin and high - 1.1 * margin <= v.high < high, v.name
    amis = RunConfig.from_yaml(CONFIGS / "amis.yaml")
    assert amis.acquisition.kind == "ucb" and amis.acquisition.beta == 2.0 and amis.objective.direction == "maximize"


def write(tmp_path, data):
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


GOOD = {
    "variables": [{"name": "Q1:BCTRL", "low": -1, "high": 1}],
    "objective": {"pvs": {"s": "SIZE"}, "expression": "s**2"},
}


def test_defaults_and_derived_names(tmp_path):
    cfg = RunConfig.from_yaml(write(tmp_path, GOOD))
    v = cfg.variables[0]
    assert (v.setpoint_pv, v.readback_pv, v.rtol, v.max_travel) == ("Q1:BCTRL", "Q1:BACT", 1e-3, None)
    assert (cfg.name, cfg.steps, cfg.end_action, cfg.initial.kind, cfg.acquisition.kind, cfg.prior.weight.kind) == (
        "run", 20, "restore", "current", "ei", "learned")
    assert cfg.objective.unit == "" and cfg.initial.run is None
    seeded = RunConfig.from_yaml(write(tmp_path, {**GOOD, "initial": {"kind": "from_run", "run": "2026"}}))
    assert seeded.initial_points({"Q1:BCTRL": 0.25}) == [{"Q1:BCTRL": 0.25}]  # the current point, measured in place


def test_a_model_knows_an_objective_pv_by_its_name_whatever_its_protocol():
    objective = {"pvs": {"sx": "pva://OTRS:XRMS", "sy": "ca://OTRS:YRMS", "q": "Q"}, "expression": "sx + sy + q"}
    assert RunConfig.model_validate({**GOOD, "objective": objective}).prior_outputs == {
        "sx": "OTRS:XRMS", "sy": "OTRS:YRMS", "q": "Q"}
    outputs = {"sx": "A", "sy": "B", "q": "C"}
    mapped = RunConfig.model_validate({**GOOD, "objective": objective, "prior": {"outputs": outputs}})
    assert mapped.prior_outputs == outputs


@pytest.mark.parametrize(
    "change, words",
    [
        ({"steps": -1}, "steps: Input should be greater than or equal to 0"),
        ({"variables": [{"name": "Q", "low": 2, "high": 1}]}, "variables.0: low 2.0 > high 1.0"),
        ({"variables": [{"name": "Q", "low": 0, "high": 1, "tolerance": 3}]}, "variables.0.tolerance: Extra inputs"),
        (
            {"objective": {"pvs": {"s": "SIZE"}, "expression": "t + 1"}},
            "objective: expression 't + 1' uses unknown name 't'",
        ),
        ({"objective": {"pvs": {"s": "SIZE"}, "expression": "s", "direction": "down"}}, "objective.direction"),
        ({"acquisition": {"kind": "pi"}}, "acquisition"),
        ({"prior": {"weight": {"kind": "correlation", "w0": 2}}}, "prior.weight.correlation.w0"),
        ({"initial": {"kind": "fixed", "points": [{"Q1:BCTRL": 5}]}}, "initial.points[0]: Q1:BCTRL = 5"),
        ({"initial": {"kind": "fixed"}}, "initial.points: give at least one point"),
        ({"initial": {"kind": "from_run"}}, "initial: give run (an earlier run's id) exactly when kind is from_run"),
        ({"initial": {"kind": "current", "run": "x"}}, "initial: give run (an earlier run's id) exactly when"),
        ({"abort": [{"channel": "SIZE"}]}, "abort.0: give below and/or above"),
        ({"end_action": "explode"}, "end_action"),
        ({"objective": {"pvs": {"s": "CAM:IMG#sigma_x"}, "expression": "s"}},
         "objective.pvs: CAM:IMG#sigma_x: an image moment is read over PV Access (pva://CAM:IMG#sigma_x)"),
        ({"objective": {"pvs": {"s": "pva://CAM:IMG?bg=1#sigma_x"}, "expression": "s"}},
         "objective.pvs: CAM:IMG?bg=1#sigma_x: image setting 'bg'"),
    ],
)
def test_errors_name_the_field(tmp_path, change, words):
    with pytest.raises(ConfigError) as err:
        RunConfig.from_yaml(write(tmp_path, {**GOOD, **change}))
    assert words in str(err.value) and "run.yaml" in str(err.value)


def test_unreadable_yaml_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="run.yaml"):
        RunConfig.from_yaml(write(tmp_path, "variables: [unclosed"))
    with pytest.raises(ConfigError, match="expected a mapping"):
        RunConfig.from_yaml(write(tmp_path, "- 1\n- 2\n"))
