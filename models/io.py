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
``trust=True`` and then wraps it as a :class:`LumeTorchModel`, a MachineModel like any other.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import structlog
import torch
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from models.base import Channel, MachineModel
from models.nn import MLPSpec, build_mlp
from models.surrogate import SurrogateModel

if TYPE_CHECKING:  # BoTorch only to write transformers: loading a model must not need it
    from botorch.models.transforms.input import AffineInputTransform

log = structlog.get_logger(__name__)

FORMAT = "heron-state-dict/1"
YAML_NAME = "model.yaml"
SHIPPED_DIR = Path(__file__).parent / "shipped"
_TRANSFORMER_CLASS = "botorch.models.transforms.input.AffineInputTransform"
_PRECISION = {torch.float32: "single", torch.float64: "double"}
_DTYPE = {v: k for k, v in _PRECISION.items()}


class UntrustedModelError(PermissionError):
    """A model file would have to be unpickled, and the caller has not said it trusts the file."""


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


def _variables(channels: tuple[Channel, ...]) -> dict[str, dict[str, Any]]:
    return {
        c.name: {
            "variable_class": "TorchScalarVariable",
            "description": c.description,
            "default_value": c.default,
            "value_range": [c.low, c.high],
            "unit": c.unit,
        }
        for c in channels
    }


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
    torch.save(model.net.state_dict(), directory / files["model"])
    torch.save(_affine(model.input_offset, model.input_scale).state_dict(), directory / files["input"])
    torch.save(_affine(model.output_offset, model.output_scale).state_dict(), directory / files["output"])
    heron = _HeronBlock(
        format=FORMAT,
        architecture=model.spec,
        transformer_class=_TRANSFORMER_CLASS,
        metadata=dict(metadata or {}),
    )
    config = {
        "model_class": "TorchModel",
        "input_variables": _variables(model.inputs),
        "output_variables": _variables(model.outputs),
        "model": files["model"],
        "input_transformers": [files["input"]],
        "output_transformers": [files["output"]],
        "output_format": "tensor",
        "device": "cpu",
        "fixed_model": True,
        "precision": _PRECISION[dtype],
        "heron": heron.model_dump(mode="json"),
    }
    path = directory / YAML_NAME
    path.write_text(yaml.safe_dump(config, sort_keys=False, default_flow_style=None))
    log.info("model_saved", path=str(path), inputs=len(model.inputs), outputs=len(model.outputs))
    return path


def to_lume_torch(model: SurrogateModel):
    """The same model as a lume-torch ``TorchModel`` (in memory), for tools built on lume-torch."""
    from lume_torch.models import TorchModel

    net = build_mlp(model.spec)
    net.load_state_dict(model.net.state_dict())
    return TorchModel(
        model=net,
        input_variables=_variables(model.inputs),
        output_variables=_variables(model.outputs),
        input_transformers=[_affine(model.input_offset, model.input_scale)],
        output_transformers=[_affine(model.output_offset, model.output_scale)],
        precision=_PRECISION[next(model.net.parameters()).dtype],
    )


def export_lume_torch(model: SurrogateModel, directory: str | Path) -> Path:
    """Write ``model`` as lume-torch itself dumps models (pickled modules), for labs without Heron.

    Heron reads such a file back only with ``trust=True``; its own format is :func:`save_model`.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / YAML_NAME
    to_lume_torch(model).dump(str(path))
    return path


# --- loading ------------------------------------------------------------------------------------


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    config = yaml.safe_load(path.read_text())
    if not isinstance(config, dict):
        raise ValueError(f"{path}: not a model YAML (top level is {type(config).__name__}, expected a mapping)")
    if config.get("model_class") != "TorchModel":
        raise ValueError(
            f"{path}: model_class is {config.get('model_class')!r}; Heron loads lume-torch 'TorchModel' files"
        )
    for field in ("input_variables", "output_variables", "model"):
        if field not in config:
            raise ValueError(f"{path}: field '{field}' is missing")
    return config


def _channels(variables: Mapping[str, Mapping[str, Any]], path: Path, field: str) -> list[Channel]:
    channels = []
    for name, var in variables.items():
        var_class = var.get("variable_class", "TorchScalarVariable")
        if var_class not in ("TorchScalarVariable", "ScalarVariable"):
            raise ValueError(f"{path}: {field}.{name} is a {var_class}; Heron models take scalar variables only")
        low, high = var.get("value_range") or (float("-inf"), float("inf"))
        default = var.get("default_value")
        try:
            channels.append(
                Channel(
                    name=name,
                    unit=var.get("unit") or "",
                    low=low,
                    high=high,
                    default=0.0 if default is None else default,
                    description=var.get("description") or "",
                )
            )
        except ValidationError as err:
            raise ValueError(f"{path}: {_describe(err, f'{field}.{name}')}") from None
    return channels


def _state_dict(directory: Path, name: Any, field: str) -> dict[str, torch.Tensor]:
    if not isinstance(name, str):
        raise ValueError(f"{directory / YAML_NAME}: field '{field}' must name one file, got {name!r}")
    file = directory / name
    if not file.is_file():
        raise FileNotFoundError(f"{field} file {file} does not exist")
    try:
        return torch.load(file, weights_only=True, map_location="cpu")
    except Exception as err:  # the unpickler's errors name no field; say which file failed
        raise ValueError(f"{field} file {file} is not a state dict loadable with weights_only=True: {err}") from err


def _load_affine(directory: Path, config: Mapping[str, Any], field: str, d: int) -> tuple[torch.Tensor, torch.Tensor]:
    files = config.get(field)
    if not isinstance(files, list) or len(files) != 1:
        raise ValueError(f"field '{field}' must list exactly one AffineInputTransform file, got {files!r}")
    # An AffineInputTransform(d)'s state dict, read without importing BoTorch (a second on a loaded box,
    # at every IOC and daemon start): exactly its two buffers, d values each.
    state = _state_dict(directory, files[0], f"{field}[0]")
    shapes = {k: tuple(v.shape) for k, v in state.items()}
    if set(state) != {"_offset", "_coefficient"} or any(math.prod(shape) != d for shape in shapes.values()):
        raise ValueError(
            f"{field}[0] does not fit an AffineInputTransform of dimension {d}: "
            f"expected _offset and _coefficient of {d} values, got {shapes}"
        )
    return state["_offset"].reshape(d).to(torch.float64), state["_coefficient"].reshape(d).to(torch.float64)


def _load_heron(path: Path, config: dict[str, Any]) -> SurrogateModel:
    try:
        heron = _HeronBlock.model_validate(config["heron"])
    except ValidationError as err:
        raise ValueError(f"{path}: {_describe(err, 'heron')}") from None
    precision = config.get("precision", "single")
    if precision not in _DTYPE:
        raise ValueError(f"{path}: precision {precision!r} is neither 'single' nor 'double'")
    inputs = _channels(config["input_variables"], path, "input_variables")
    outputs = _channels(config["output_variables"], path, "output_variables")
    in_offset, in_scale = _load_affine(path.parent, config, "input_transformers", len(inputs))
    out_offset, out_scale = _load_affine(path.parent, config, "output_transformers", len(outputs))
    model = SurrogateModel(inputs, outputs, heron.architecture, in_offset, in_scale, out_offset, out_scale)
    model.net.to(_DTYPE[precision])
    try:
        model.net.load_state_dict(_state_dict(path.parent, config["model"], "model"))
    except RuntimeError as err:
        raise ValueError(f"{path}: model weights do not fit the architecture {heron.architecture}: {err}") from err
    return model.eval().requires_grad_(False)  # loaded to be used: a prior's weights take no gradient


def load_model(path: str | Path, trust: bool = False) -> MachineModel:
    """Load a model YAML: Heron's own (state dicts only) or any lume-torch TorchModel with scalar variables.

    Another lab's lume-torch files are pickles; unpickling executes code from the file, so they load
    only with ``trust=True``. Heron's own files never need it. The model comes back frozen, in eval
    mode: ``requires_grad_(True)`` it to train further.
    """
    path = Path(path)
    config = _read_yaml(path)
    model: MachineModel
    if "heron" in config:
        model = _load_heron(path, config)
    elif not trust:
        raise UntrustedModelError(
            f"{path} is a lume-torch model whose model and transformer files are pickled torch modules. "
            "Unpickling runs arbitrary code stored in the file, so Heron loads it only if you trust where "
            "it came from: load_model(path, trust=True). Heron's own models are state dicts and need no trust."
        )
    else:
        from lume_torch.models import TorchModel

        log.warning("loading_pickled_model", path=str(path), reason="trust=True")
        _channels(config["input_variables"], path, "input_variables")  # scalar-only check before unpickling
        _channels(config["output_variables"], path, "output_variables")
        model = LumeTorchModel(TorchModel(str(path)))
    log.info("model_loaded", path=str(path), kind=type(model).__name__)
    return model


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The free-form ``heron.metadata`` of a Heron model YAML (empty for other labs' files)."""
    return dict(_read_yaml(Path(path)).get("heron", {}).get("metadata", {}))


# --- other labs' models -------------------------------------------------------------------------


class LumeTorchModel(MachineModel):
    """A lume-torch ``TorchModel`` with scalar variables as a MachineModel (PV units in and out).

    Forward runs lume-torch's own transformer chain, so the semantics are exactly lume-torch's;
    it skips lume-torch's range validation (Heron's guard checks bounds before any write).
    """

    def __init__(self, torch_model):
        from lume_torch.variables import TorchScalarVariable

        path = Path("<in memory>")
        for var in torch_model.input_variables + torch_model.output_variables:
            if not isinstance(var, TorchScalarVariable):
                raise ValueError(f"variable {var.name} is a {type(var).__name__}; Heron takes scalar variables only")
        inputs = _channels({v.name: v.model_dump() for v in torch_model.input_variables}, path, "input_variables")
        outputs = _channels({v.name: v.model_dump() for v in torch_model.output_variables}, path, "output_variables")
        super().__init__(inputs, outputs)
        self.torch_model = torch_model
        # Registered so that .eval(), .to() and parameters() see the wrapped modules.
        self.net = torch_model.model
        self.transformers = torch.nn.ModuleList(
            t
            for t in torch_model.input_transformers + torch_model.output_transformers
            if isinstance(t, torch.nn.Module)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-1]
        z = x.reshape(-1, x.shape[-1]).to(self.torch_model.dtype)
        y = self.torch_model._transform_outputs(self.torch_model.model(self.torch_model._transform_inputs(z)))
        return y.reshape(*batch, len(self.outputs)).to(torch.float64)


# --- shipped models -----------------------------------------------------------------------------

_NAME = re.compile(r"^[A-Za-z0-9_]+$")


def shipped_path(name: str) -> Path:
    """Where the shipped model ``name`` lives (the file may not exist yet: check ``.exists()``)."""
    if not _NAME.match(name):
        raise ValueError(f"shipped model name {name!r}: use letters, digits and underscores only")
    return SHIPPED_DIR / name / YAML_NAME


def shipped_names() -> list[str]:
    return sorted(p.parent.name for p in SHIPPED_DIR.glob(f"*/{YAML_NAME}"))


def load_shipped(name: str) -> MachineModel:
    path = shipped_path(name)
    if not path.exists():
        raise FileNotFoundError(f"no shipped model {name!r} (shipped: {shipped_names()}); train it with `heron train`")
    return load_model(path)
