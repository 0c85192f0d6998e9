"""Saving and loading machine models in the lume-torch model format.

A lume-torch ``TorchModel`` YAML names its input and output variables (``TorchScalarVariable`` with
``value_range``, ``default_value``, ``unit``), a ``model`` file and lists of ``input_transformers`` and
``output_transformers`` files. lume-torch writes those files with ``torch.save(module)``: pickles, and
unpickling runs whatever code the file carries.

Heron writes the same YAML, with the same fields and the same transformer semantics (botorch's
``AffineInputTransform``: ``transform`` in front of the network, ``untransform`` behind it), but every
file it names is a **state dict**, loaded with ``torch.load(weights_only=True)``. What a state dict
cannot say, the architecture, goes into an extra ``heron:`` block that lume-torch ignores::

    model_class: TorchModel
    input_variables: {QUAD:...: {variable_class: TorchScalarVariable, value_range: [-4, 4], ...}}
    output_variables: {...}
    model: model.pt                              # state dict of models.nn.build_mlp(architecture)
    input_transformers: [input_transformer.pt]   # state dict of AffineInputTransform(d)
    output_transformers: [output_transformer.pt]
    precision: single
    heron:
      format: heron-state-dict/1
      architecture: {n_inputs: 5, n_outputs: 1, hidden: [20, 20], activation: tanh, ...}
      transformer_class: botorch.models.transforms.input.AffineInputTransform
      metadata: {...}                            # free-form: training seed, epochs, accuracy

A YAML without the ``heron:`` block is another lab's lume-torch model. Heron loads it only with
``trust=True`` (and, where ``trusted_folders`` are given, only if every file it unpickles lies under
one of them) and then wraps it as a :class:`LumeTorchModel`, a MachineModel like any other.
:func:`export_lume_torch` writes Heron's models the other way round, for lume-torch itself.

Every save and load checks that each variable's default lies in its ``value_range`` (lume-torch
refuses a file where it does not) and names the variable that breaks it.
"""

from __future__ import annotations

import math
import re
import shutil
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import structlog
import torch
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from models.base import Channel, MachineModel
from models.errors import ModelError
from models.nn import EvalPath, MLPSpec, build_mlp
from models.surrogate import SurrogateModel

if TYPE_CHECKING:  # BoTorch only to write transformers, lume-torch only to convert: loading a model needs neither
    from botorch.models.transforms.input import AffineInputTransform
    from lume_torch.models import TorchModel

log = structlog.get_logger(__name__)

FORMAT = "heron-state-dict/1"
YAML_NAME = "model.yaml"
SHIPPED_DIR = Path(__file__).parent / "shipped"
_TRANSFORMER_CLASS = "botorch.models.transforms.input.AffineInputTransform"
_PRECISION = {torch.float32: "single", torch.float64: "double"}
_DTYPE = {v: k for k, v in _PRECISION.items()}


class UntrustedModelError(ModelError, PermissionError):
    """A model file would have to be unpickled, and a trust rule refuses it (the message says which)."""


class ModelFileError(ModelError, ValueError):
    """A model file that cannot be loaded; the message names the file and what is wrong."""


class _HeronBlock(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["heron-state-dict/1"]
    architecture: MLPSpec
    transformer_class: Literal["botorch.models.transforms.input.AffineInputTransform"]
    metadata: dict[str, Any] = {}


def _describe(err: ValidationError, prefix: str) -> str:
    """pydantic's errors as 'prefix.field: message', joined by '; ', so the field is named in full."""
    return "; ".join(
        f"{'.'.join([prefix, *map(str, e['loc'])])}: {e['msg']}" for e in err.errors(include_url=False)
    )


# --- saving -------------------------------------------------------------------------------------


def _variables(channels: tuple[Channel, ...], field: str) -> dict[str, dict[str, Any]]:
    """The lume-torch variables of ``channels``, each checked again (a ``model_copy`` skips validation)."""
    out = {}
    for c in channels:
        try:
            Channel.model_validate(c.model_dump())
        except ValidationError as err:
            raise ValueError(_describe(err, f"{field}.{c.name}")) from None
        var: dict[str, Any] = {
            "variable_class": "TorchScalarVariable",
            "description": c.description,
            "default_value": c.default,
            "value_range": [c.low, c.high],
            "unit": c.unit,
        }
        if c.read_only:
            var["read_only"] = True
        out[c.name] = var
    return out


def _affine(offset: torch.Tensor, scale: torch.Tensor) -> AffineInputTransform:
    """lume-torch's transformer for ``(x - offset) / scale`` in front, ``y · scale + offset`` behind."""
    from botorch.models.transforms.input import AffineInputTransform

    return AffineInputTransform(len(offset), coefficient=scale.clone(), offset=offset.clone())


def save_model(
    model: SurrogateModel, directory: str | Path, metadata: Mapping[str, Any] | None = None
) -> Path:
    """Write ``model`` as ``directory/model.yaml`` plus state-dict files; returns the YAML's path."""
    if not isinstance(model, SurrogateModel):
        raise TypeError(f"save_model writes Heron's SurrogateModel, not {type(model).__name__}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    dtype = next(model.net.parameters()).dtype
    if dtype not in _PRECISION:
        raise ValueError(f"network dtype {dtype} is neither float32 nor float64")
    files = {"model": "model.pt", "input": "input_transformer.pt", "output": "output_transformer.pt"}
    variables = _variables(model.inputs, "input_variables"), _variables(model.outputs, "output_variables")
    torch.save(model.net.state_dict(), directory / files["model"])
    torch.save(_affine(model.input_offset, model.input_scale).state_dict(), directory / files["input"])
    torch.save(_affine(model.output_offset, model.output_scale).state_dict(), directory / files["output"])
    heron = _HeronBlock(
        format=FORMAT,
        architecture=model.spec,
        transformer_class=_TRANSFORMER_CLASS,
        metadata=dict(metadata or {}),
    )
    config = {**_torch_model_yaml(variables, files, dtype), "heron": heron.model_dump(mode="json")}
    path = directory / YAML_NAME
    path.write_text(yaml.safe_dump(config, sort_keys=False, default_flow_style=None))
    log.info("model_saved", path=str(path), inputs=len(model.inputs), outputs=len(model.outputs))
    return path


def _torch_model_yaml(variables: tuple[Any, Any], files: dict[str, str], dtype: torch.dtype) -> dict[str, Any]:
    """A lume-torch TorchModel's YAML: its variables, and the files of its network and transformers."""
    return {
        "model_class": "TorchModel",
        "input_variables": variables[0],
        "output_variables": variables[1],
        "model": files["model"],
        "input_transformers": [files["input"]],
        "output_transformers": [files["output"]],
        "output_format": "tensor",
        "device": "cpu",
        "fixed_model": True,
        "precision": _PRECISION[dtype],
    }


def _frozen_net(model: SurrogateModel) -> torch.nn.Module:
    net = build_mlp(model.spec).to(next(model.net.parameters()).dtype)
    net.load_state_dict(model.net.state_dict())
    return net.eval().requires_grad_(False)


def to_lume_torch(model: SurrogateModel) -> TorchModel:
    """The same model as a lume-torch ``TorchModel`` (in memory), for tools built on lume-torch."""
    from lume_torch.models import TorchModel

    return TorchModel(
        model=_frozen_net(model),
        input_variables=_variables(model.inputs, "input_variables"),
        output_variables=_variables(model.outputs, "output_variables"),
        input_transformers=[_affine(model.input_offset, model.input_scale)],
        output_transformers=[_affine(model.output_offset, model.output_scale)],
        precision=_PRECISION[next(model.net.parameters()).dtype],
    )


def export_lume_torch(model: SurrogateModel, directory: str | Path) -> Path:
    """Write ``model`` as a lume-torch TorchModel folder, for labs that use lume-torch without Heron.

    The network is TorchScript (``model.jit``: it loads without Heron's classes), the transformers
    are pickled botorch ``AffineInputTransform`` modules, as lume-torch writes them. lume-torch
    evaluates it to Heron's own outputs. Heron reads such a folder back only with ``trust=True``;
    its own format is :func:`save_model`.
    """
    if not isinstance(model, SurrogateModel):
        raise TypeError(f"export_lume_torch writes Heron's SurrogateModel, not {type(model).__name__}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    files = {"model": "model.jit", "input": "input_transformer.pt", "output": "output_transformer.pt"}
    variables = _variables(model.inputs, "input_variables"), _variables(model.outputs, "output_variables")
    with warnings.catch_warnings():  # torch 2.13 deprecates TorchScript; lume-torch loads it (torch.jit.load)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(_frozen_net(model)), str(directory / files["model"]))
    torch.save(_affine(model.input_offset, model.input_scale).eval(), directory / files["input"])
    torch.save(_affine(model.output_offset, model.output_scale).eval(), directory / files["output"])
    config = _torch_model_yaml(variables, files, next(model.net.parameters()).dtype)
    path = directory / YAML_NAME
    path.write_text(yaml.safe_dump(config, sort_keys=False, default_flow_style=None))
    log.info("model_exported", path=str(path), format="lume-torch")
    return path


# --- loading ------------------------------------------------------------------------------------


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    try:
        config = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ModelFileError(f"{path}: not readable as YAML: {err}") from None
    if not isinstance(config, dict):
        raise ModelFileError(f"{path}: not a model YAML (top level is {type(config).__name__}, expected a mapping)")
    if config.get("model_class") != "TorchModel":
        raise ModelFileError(
            f"{path}: model_class is {config.get('model_class')!r}; Heron loads lume-torch 'TorchModel' files"
        )
    for field in ("input_variables", "output_variables", "model"):
        if field not in config:
            raise ModelFileError(f"{path}: field '{field}' is missing")
    for field in ("input_variables", "output_variables"):
        if not isinstance(config[field], dict) or not all(isinstance(v, dict) for v in config[field].values()):
            raise ModelFileError(f"{path}: field '{field}' must map each variable's name to its fields")
    return config


def _channels(variables: Mapping[str, Mapping[str, Any]], path: Path, field: str) -> list[Channel]:
    """Channels of lume-torch variables. A missing range is unbounded; a missing default (lume-torch
    allows one for outputs) is the range's point nearest 0."""
    channels = []
    for name, var in variables.items():
        var_class = var.get("variable_class", "TorchScalarVariable")
        if var_class not in ("TorchScalarVariable", "ScalarVariable"):
            raise ModelFileError(f"{path}: {field}.{name} is a {var_class}; Heron models take scalar variables only")
        low, high = var.get("value_range") or (-math.inf, math.inf)
        default = var.get("default_value")
        try:
            channels.append(
                Channel(
                    name=name,
                    unit=var.get("unit") or "",
                    low=low,
                    high=high,
                    default=min(max(0.0, low), high) if default is None else default,
                    description=var.get("description") or "",
                    read_only=bool(var.get("read_only", var.get("is_constant", False))),
                )
            )
        except (ValidationError, TypeError) as err:
            what = _describe(err, f"{field}.{name}") if isinstance(err, ValidationError) else f"{field}.{name}: {err}"
            raise ModelFileError(f"{path}: {what}") from None
    return channels


def _state_dict(directory: Path, name: Any, field: str) -> dict[str, torch.Tensor]:
    if not isinstance(name, str):
        raise ModelFileError(f"{directory / YAML_NAME}: field '{field}' must name one file, got {name!r}")
    file = directory / name
    if not file.is_file():
        raise FileNotFoundError(f"{field} file {file} does not exist")
    try:
        return torch.load(file, weights_only=True, map_location="cpu")
    except Exception as err:  # the unpickler's errors name no field; say which file failed
        raise ModelFileError(f"{field} file {file} is not a state dict loadable with weights_only=True: {err}") from err


def _load_affine(directory: Path, config: Mapping[str, Any], field: str, d: int) -> tuple[torch.Tensor, torch.Tensor]:
    files = config.get(field)
    if not isinstance(files, list) or len(files) != 1:
        raise ModelFileError(f"field '{field}' must list exactly one AffineInputTransform file, got {files!r}")
    # An AffineInputTransform(d)'s state dict, read without importing BoTorch (a second on a loaded box,
    # at every IOC and daemon start): exactly its two buffers, d values each.
    state = _state_dict(directory, files[0], f"{field}[0]")
    shapes = {k: tuple(v.shape) for k, v in state.items()}
    if set(state) != {"_offset", "_coefficient"} or any(math.prod(shape) != d for shape in shapes.values()):
        raise ModelFileError(
            f"{field}[0] does not fit an AffineInputTransform of dimension {d}: "
            f"expected _offset and _coefficient of {d} values, got {shapes}"
        )
    return state["_offset"].reshape(d).to(torch.float64), state["_coefficient"].reshape(d).to(torch.float64)


def _load_heron(path: Path, config: dict[str, Any]) -> SurrogateModel:
    try:
        heron = _HeronBlock.model_validate(config["heron"])
    except ValidationError as err:
        raise ModelFileError(f"{path}: {_describe(err, 'heron')}") from None
    precision = config.get("precision", "single")
    if precision not in _DTYPE:
        raise ModelFileError(f"{path}: precision {precision!r} is neither 'single' nor 'double'")
    inputs = _channels(config["input_variables"], path, "input_variables")
    outputs = _channels(config["output_variables"], path, "output_variables")
    in_offset, in_scale = _load_affine(path.parent, config, "input_transformers", len(inputs))
    out_offset, out_scale = _load_affine(path.parent, config, "output_transformers", len(outputs))
    model = SurrogateModel(inputs, outputs, heron.architecture, in_offset, in_scale, out_offset, out_scale)
    model.net.to(_DTYPE[precision])
    try:
        model.net.load_state_dict(_state_dict(path.parent, config["model"], "model"))
    except RuntimeError as err:
        raise ModelFileError(f"{path}: model weights do not fit the architecture {heron.architecture}: {err}") from err
    return model.eval().requires_grad_(False)  # loaded to be used: a prior's weights take no gradient


def _pickled_files(path: Path, config: Mapping[str, Any]) -> dict[str, Path]:
    """The files a lume-torch YAML has unpickled (field → resolved path), each relative to the YAML's
    folder. lume-torch would also look in the working directory; Heron loads only what lies beside
    the names it checked."""
    named: list[tuple[str, Any]] = [("model", config["model"])]
    for field in ("input_transformers", "output_transformers"):
        files = config.get(field) or []
        if not isinstance(files, list):
            raise ModelFileError(f"{path}: field '{field}' must be a list of files")
        named += [(f"{field}[{i}]", f) for i, f in enumerate(files)]
    out = {}
    for field, name in named:
        if not isinstance(name, str):
            raise ModelFileError(f"{path}: field '{field}' must name a file, got {name!r}")
        file = (path.parent / name).resolve()
        if not file.is_file():
            raise FileNotFoundError(f"{path}: {field} file {file} does not exist")
        out[field] = file
    return out


def _check_trust(path: Path, files: Mapping[str, Path], trust: bool, folders: Sequence[Path] | None) -> None:
    """The trust rules, each refusal saying which (the rule first: a status line may be cut short)."""
    if not trust:
        raise UntrustedModelError(
            "not trusted: a lume-torch model of pickled files, which run any code they hold when loaded. Trust it "
            "with --trust-model (command line) or `prior.trust: true` (run config; the daemon also needs it under "
            f"`heron serve --trusted-models DIR`). Heron's own models are state dicts and need no trust: {path}"
        )
    if folders is None:
        return
    if not folders:
        raise UntrustedModelError(
            "prior.trust is set, but no trusted model folder is given (--trusted-models DIR of `heron serve` or "
            f"`heron config check`, or HERON_TRUSTED_MODELS), so no file is unpickled: {path}"
        )
    roots = [Path(f).resolve() for f in folders]
    outside = [f"{field} {file}" for field, file in files.items() if not any(file.is_relative_to(r) for r in roots)]
    if outside:
        raise UntrustedModelError(
            f"prior.trust is set, but {len(outside)} of the files to unpickle lie outside the trusted model folders "
            f"(--trusted-models {' '.join(map(str, roots))}): {'; '.join(outside)}"
        )


def load_model(
    path: str | Path, trust: bool = False, trusted_folders: Sequence[str | Path] | None = None
) -> MachineModel:
    """Load a model YAML: Heron's own (state dicts only) or any lume-torch TorchModel with scalar variables.

    Another lab's lume-torch files are pickles; unpickling executes code from the file, so they load
    only with ``trust=True``, and, when ``trusted_folders`` is given (the daemon's rule), only if every
    file to unpickle lies under one of them (symbolic links resolved). Heron's own files never need it.
    The model comes back frozen, in eval mode: ``requires_grad_(True)`` it to train further.
    """
    path = Path(path)
    config = _read_yaml(path)
    model: MachineModel
    if "heron" in config:
        model = _load_heron(path, config)
    else:
        from lume_torch.models import TorchModel

        # scalar-only and default-in-range checks, and the trust rules, before anything is unpickled
        _channels(config["input_variables"], path, "input_variables")
        _channels(config["output_variables"], path, "output_variables")
        files = _pickled_files(path, config)
        _check_trust(path, files, trust, None if trusted_folders is None else [Path(f) for f in trusted_folders])
        log.warning("loading_pickled_model", path=str(path), files=[str(f) for f in files.values()])
        resolved = {
            **config,
            "model": str(files["model"]),
            "input_transformers": [str(f) for k, f in files.items() if k.startswith("input_transformers")],
            "output_transformers": [str(f) for k, f in files.items() if k.startswith("output_transformers")],
        }
        try:
            model = LumeTorchModel(TorchModel(resolved))
        except Exception as err:  # unpickled code may raise anything: say which file failed
            raise ModelFileError(f"{path}: lume-torch could not load it: {type(err).__name__}: {err}") from err
    log.info("model_loaded", path=str(path), kind=type(model).__name__)
    return model.eval().requires_grad_(False)


def update_variables(path: str | Path, channels: Sequence[Channel], out: str | Path) -> Path:
    """Heron's model YAML at `path`, its variables rewritten from `channels` (by name): ranges,
    defaults, units and descriptions as the machine defines them now, written with the weight files
    (as they are) into the folder `out` (`path`'s own folder: in place). The file must load afterwards.
    For models saved before a channel definition was corrected."""
    path, out = Path(path), Path(out)
    config = _read_yaml(path)
    if "heron" not in config:
        raise ModelFileError(f"{path}: not a Heron model (no heron: block); only Heron's own files are rewritten")
    by_name = {c.name: c for c in channels}
    for field in ("input_variables", "output_variables"):
        unknown = [n for n in config[field] if n not in by_name]
        if unknown:
            raise ModelFileError(f"{path}: {field} {unknown} are not channels of the machine")
        config[field] = _variables(tuple(by_name[n] for n in config[field]), field)
    if out.resolve() != path.parent.resolve():
        shutil.copytree(path.parent, out, dirs_exist_ok=True)
    path = out / path.name
    path.write_text(yaml.safe_dump(config, sort_keys=False, default_flow_style=None))
    load_model(path)
    log.info("model_variables_updated", path=str(path))
    return path


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The free-form ``heron.metadata`` of a Heron model YAML (empty for other labs' files)."""
    return dict(_read_yaml(Path(path)).get("heron", {}).get("metadata", {}))


# --- other labs' models -------------------------------------------------------------------------


class LumeTorchModel(MachineModel):
    """A lume-torch ``TorchModel`` with scalar variables as a MachineModel (PV units in and out).

    Forward runs lume-torch's own transformer chain in the model's precision (float32 or float64;
    Heron's float64 goes in and comes out), so the semantics are exactly lume-torch's. It skips
    lume-torch's input validation: ranges, dtype and read-only inputs (Heron's guard checks bounds
    before any write; a read-only input is served read-only at its default). An output without a
    default takes the model's value at the default inputs.
    """

    def __init__(self, torch_model: TorchModel) -> None:
        from lume_torch.variables import TorchScalarVariable

        path = Path("<in memory>")
        for var in torch_model.input_variables + torch_model.output_variables:
            if not isinstance(var, TorchScalarVariable):
                raise ModelFileError(
                    f"variable {var.name} is a {type(var).__name__}; Heron takes scalar variables only"
                )
        dump = {v.name: v.model_dump() for v in torch_model.input_variables}, {
            v.name: v.model_dump() for v in torch_model.output_variables
        }
        inputs = _channels(dump[0], path, "input_variables")
        outputs = _channels(dump[1], path, "output_variables")
        super().__init__(inputs, outputs)
        self.torch_model = torch_model
        # lume-torch's `dtype` casts the model and its transformers to their precision at every read
        # (0.25-0.4 ms; a forward pass at 8 points took 1.3-1.4 ms with it, 0.7-0.9 without): read once.
        self._dtype = torch_model.dtype
        # Registered so that .eval(), .to() and parameters() see the wrapped modules.
        self.net = torch_model.model
        self._run_net = EvalPath(self.net)
        self.transformers = torch.nn.ModuleList(
            t
            for t in torch_model.input_transformers + torch_model.output_transformers
            if isinstance(t, torch.nn.Module)
        )
        if any(v.get("default_value") is None for v in dump[1].values()):
            with torch.no_grad():
                y = self(self.defaults())
            self.outputs = tuple(
                c.model_copy(update={"default": float(y[i])})
                if dump[1][c.name].get("default_value") is None and c.low <= float(y[i]) <= c.high
                else c
                for i, c in enumerate(outputs)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-1]
        z = x.reshape(-1, x.shape[-1]).to(self._dtype)
        y = self.torch_model._transform_outputs(self._run_net(self.torch_model._transform_inputs(z)))
        return y.reshape(*batch, len(self.outputs)).to(torch.float64)


# --- shipped models -----------------------------------------------------------------------------

_NAME = re.compile(r"^[A-Za-z0-9_]+$")


def shipped_path(name: str) -> Path:
    """Where the shipped model ``name`` lives (the file may not exist yet: check ``.exists()``)."""
    if not _NAME.match(name):
        raise ValueError(f"shipped model name {name!r}: use letters, digits and underscores only")
    return SHIPPED_DIR / name / YAML_NAME


def is_shipped(name: str) -> bool:
    """Whether `name` is a shipped model (False for anything that is not a valid name)."""
    return bool(_NAME.match(name)) and shipped_path(name).exists()


def shipped_names() -> list[str]:
    return sorted(p.parent.name for p in SHIPPED_DIR.glob(f"*/{YAML_NAME}"))


def load_shipped(name: str) -> MachineModel:
    path = shipped_path(name)
    if not path.exists():
        raise FileNotFoundError(f"no shipped model {name!r} (shipped: {shipped_names()}); train it with `heron train`")
    return load_model(path)
