"""Calibration layers: trainable offset and scale on a frozen model's inputs and outputs, in PV units.

A machine's PV readings rarely mean exactly what the model's inputs mean: a solenoid's field is
off by an offset, a quad's excitation by a few per cent. As in the paper, the model is frozen and
linear nodes are put in front of each input and behind each output,

    y = s_out · base(s_in · x + o_in) + o_out

and only ``s`` and ``o`` are fitted to measured (x, y) pairs. The fitted values stay readable:
"the model's solenoid is the PV plus 0.004 kG·m". The optimizer works on them divided by each
channel's span, so offsets of a 0.1 kG·m solenoid and a 1000 µm beam size are equally easy to move.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Literal

import structlog
import torch
import yaml
from pydantic import BaseModel, ConfigDict
from torch import nn

from models.base import Channel, MachineModel

log = structlog.get_logger(__name__)

FORMAT = "heron-calibration/1"


class Term(BaseModel):
    """One channel's calibration: the model sees ``scale · pv + offset`` (inputs) or emits it (outputs)."""

    model_config = ConfigDict(extra="forbid")

    offset: float = 0.0
    scale: float = 1.0
    fit_offset: bool = False
    fit_scale: bool = False


class CalibrationReport(BaseModel):
    optimizer: str
    n_samples: int
    outputs: list[str]
    loss: str
    l2: float
    loss_before: float  # mean squared error over the fitted outputs (or their logs), each over its std
    loss_after: float
    mae_before: dict[str, float]  # PV units
    mae_after: dict[str, float]
    inputs_fitted: dict[str, Term]
    outputs_fitted: dict[str, Term]
    iterations: int
    seconds: float


class _CalibrationFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["heron-calibration/1"]
    inputs: dict[str, Term]
    outputs: dict[str, Term]
    report: CalibrationReport | None = None


def _span(c: Channel) -> float:
    """The size a change of this channel is measured against."""
    span = c.high - c.low
    if math.isfinite(span) and span > 0:
        return span
    return abs(c.default) if c.default else 1.0


def _mask(channels: Sequence[Channel], names: Iterable[str] | None, default: Iterable[str], what: str) -> torch.Tensor:
    if isinstance(names, str):
        raise TypeError(f"{what}: give a list of channel names, not the string {names!r}")
    names = list(default if names is None else names)
    known = [c.name for c in channels]
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise ValueError(f"{what}: unknown channels {unknown}; the model has {known}")
    return torch.tensor([c.name in names for c in channels])


class CalibratedModel(MachineModel):
    """``base`` (frozen, eval mode) behind per-input and in front of per-output offset and scale.

    The ``input_offsets`` … ``output_scales`` arguments name the channels whose term is fitted;
    by default every non-fixed input gets an offset and a scale and the outputs get none.
    """

    # registered under these names in __init__: which terms are fitted, their raw values, channel spans
    _input_offset_mask: torch.Tensor
    _input_scale_mask: torch.Tensor
    _output_offset_mask: torch.Tensor
    _output_scale_mask: torch.Tensor
    _input_offset_raw: nn.Parameter
    _input_scale_raw: nn.Parameter
    _output_offset_raw: nn.Parameter
    _output_scale_raw: nn.Parameter
    _input_span: torch.Tensor
    _output_span: torch.Tensor

    def __init__(
        self,
        base: MachineModel,
        input_offsets: Iterable[str] | None = None,
        input_scales: Iterable[str] | None = None,
        output_offsets: Iterable[str] | None = None,
        output_scales: Iterable[str] | None = None,
    ):
        super().__init__(base.inputs, base.outputs)
        self.base = base.eval().requires_grad_(False)
        free = [c.name for c in base.inputs if not c.fixed]
        masks = {
            "input_offset": _mask(base.inputs, input_offsets, free, "input_offsets"),
            "input_scale": _mask(base.inputs, input_scales, free, "input_scales"),
            "output_offset": _mask(base.outputs, output_offsets, (), "output_offsets"),
            "output_scale": _mask(base.outputs, output_scales, (), "output_scales"),
        }
        for name, mask in masks.items():
            self.register_buffer(f"_{name}_mask", mask)
            # raw parameters are in channel spans (offsets) and relative change (scales); zero = identity
            self.register_parameter(f"_{name}_raw", nn.Parameter(torch.zeros(len(mask), dtype=torch.float64),
                                                                 requires_grad=False))
        self.register_buffer("_input_span", torch.tensor([_span(c) for c in base.inputs], dtype=torch.float64))
        self.register_buffer("_output_span", torch.tensor([_span(c) for c in base.outputs], dtype=torch.float64))
        self.report: CalibrationReport | None = None

    # --- the calibration in PV units ------------------------------------------------------------

    @property
    def input_offset(self) -> torch.Tensor:
        return self._input_offset_mask * self._input_offset_raw * self._input_span

    @property
    def input_scale(self) -> torch.Tensor:
        return 1.0 + self._input_scale_mask * self._input_scale_raw

    @property
    def output_offset(self) -> torch.Tensor:
        return self._output_offset_mask * self._output_offset_raw * self._output_span

    @property
    def output_scale(self) -> torch.Tensor:
        return 1.0 + self._output_scale_mask * self._output_scale_raw

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.base(x.to(torch.float64) * self.input_scale + self.input_offset)
        return y * self.output_scale + self.output_offset

    def train(self, mode: bool = True) -> CalibratedModel:
        super().train(mode)
        self.base.eval()  # the frozen model never leaves eval mode (no dropout in a prior)
        return self

    def terms(self) -> tuple[dict[str, Term], dict[str, Term]]:
        """The fitted terms by channel name: (inputs, outputs), only channels with a fitted term."""

        def collect(channels: Sequence[Channel], offset: torch.Tensor, scale: torch.Tensor, fit_offset: torch.Tensor,
                    fit_scale: torch.Tensor) -> dict[str, Term]:
            return {
                c.name: Term(offset=float(offset[i]), scale=float(scale[i]),
                             fit_offset=bool(fit_offset[i]), fit_scale=bool(fit_scale[i]))
                for i, c in enumerate(channels)
                if fit_offset[i] or fit_scale[i]
            }

        with torch.no_grad():
            return (
                collect(self.inputs, self.input_offset, self.input_scale, self._input_offset_mask,
                        self._input_scale_mask),
                collect(self.outputs, self.output_offset, self.output_scale, self._output_offset_mask,
                        self._output_scale_mask),
            )

    # --- fitting --------------------------------------------------------------------------------

    def fit(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        output_names: Sequence[str] | None = None,
        optimizer: Literal["lbfgs", "adam"] = "lbfgs",
        steps: int = 100,
        lr: float = 0.01,
        loss: Literal["mse", "log"] = "mse",
        l2: float = 0.0,
    ) -> CalibrationReport:
        """Fit the calibration terms to measured pairs and return a report (also kept as ``.report``).

        ``x`` is ``[n, n_inputs]`` in PV units; ``y`` is ``[n, len(output_names)]`` (default: all
        outputs). NaN in ``y`` marks an output not measured in that sample. The loss is the mean
        squared error of each output divided by its standard deviation in ``y``, so outputs of
        different units weigh alike. ``steps`` counts L-BFGS iterations or Adam steps.
        """
        names = list(output_names or self.output_names)
        x, y = self._fit_data(x, y, names, loss, l2)
        columns = [self.output_names.index(n) for n in names]
        measured = torch.isfinite(y)
        y_filled = torch.where(measured, y, 1.0)
        target = y_filled.log() if loss == "log" else y_filled
        std = torch.stack([target[measured[:, j], j].std() for j in range(len(names))]).clamp_min(1e-12)

        def loss_and_mae() -> tuple[torch.Tensor, torch.Tensor]:
            pred = self(x)[:, columns]
            mae = torch.where(measured, pred - y_filled, 0.0).abs().sum(0) / measured.sum(0)
            pred = pred.clamp_min(1e-300).log() if loss == "log" else pred
            err = torch.where(measured, pred - target, 0.0)
            return ((err / std) ** 2).sum() / measured.sum(), mae

        with torch.no_grad():
            loss_before, mae_before = loss_and_mae()
        params = [p for name, p in self.named_parameters(recurse=False)
                  if getattr(self, name.replace("_raw", "_mask")).any()]
        if not params:
            raise ValueError("nothing to fit: no input or output term is selected for calibration")
        def objective() -> torch.Tensor:
            return loss_and_mae()[0] + l2 * sum((p * p).sum() for p in params)

        start = time.perf_counter()
        for p in params:
            p.requires_grad_(True)
        try:
            iterations = self._optimize(params, objective, optimizer, steps, lr)
        finally:
            for p in params:
                p.requires_grad_(False)  # used as a prior, the calibration takes no gradient
        with torch.no_grad():
            loss_after, mae_after = loss_and_mae()
        inputs_fitted, outputs_fitted = self.terms()
        self.report = CalibrationReport(
            optimizer=optimizer,
            loss=loss,
            l2=l2,
            n_samples=x.shape[0],
            outputs=names,
            loss_before=float(loss_before),
            loss_after=float(loss_after),
            mae_before=dict(zip(names, mae_before.tolist())),
            mae_after=dict(zip(names, mae_after.tolist())),
            inputs_fitted=inputs_fitted,
            outputs_fitted=outputs_fitted,
            iterations=iterations,
            seconds=time.perf_counter() - start,
        )
        log.info("calibration fitted", loss_before=self.report.loss_before, loss_after=self.report.loss_after,
                 iterations=iterations, seconds=round(self.report.seconds, 3))
        return self.report

    def _fit_data(self, x: torch.Tensor, y: torch.Tensor, names: list[str], loss: str,
                  l2: float) -> tuple[torch.Tensor, torch.Tensor]:
        """`x` and `y` as float64, once every argument of `fit` is found usable (ValueError naming it if not)."""
        unknown = sorted(set(names) - set(self.output_names))
        if unknown:
            raise ValueError(f"output_names: unknown outputs {unknown}; the model has {self.output_names}")
        x, y = torch.as_tensor(x, dtype=torch.float64), torch.as_tensor(y, dtype=torch.float64)
        if x.ndim != 2 or x.shape[1] != len(self.inputs):
            raise ValueError(f"x has shape {tuple(x.shape)}, expected [n, {len(self.inputs)}]")
        if y.shape != (x.shape[0], len(names)):
            raise ValueError(f"y has shape {tuple(y.shape)}, expected [{x.shape[0]}, {len(names)}]")
        if not torch.isfinite(x).all():
            raise ValueError("x contains NaN or inf")
        measured = torch.isfinite(y)
        if measured.sum(0).min() < 2:
            raise ValueError("every fitted output needs at least 2 finite measurements")
        if l2 < 0:
            raise ValueError(f"l2 must be >= 0, got {l2}")
        if loss not in ("mse", "log"):
            raise ValueError(f"loss {loss!r}: choose 'mse' or 'log'")
        if loss == "log" and (y[measured] <= 0).any():
            raise ValueError("loss='log' needs positive measurements")
        return x, y

    @staticmethod
    def _optimize(params: list[nn.Parameter], loss_fn: Callable[[], torch.Tensor], optimizer: str, steps: int,
                  lr: float) -> int:
        if optimizer == "lbfgs":
            lbfgs = torch.optim.LBFGS(params, lr=1.0, max_iter=steps, line_search_fn="strong_wolfe",
                                      tolerance_grad=1e-10, tolerance_change=1e-14)

            def closure() -> torch.Tensor:
                lbfgs.zero_grad()
                loss = loss_fn()
                loss.backward()
                return loss

            lbfgs.step(closure)
            return int(lbfgs.state[params[0]].get("n_iter", 0))
        if optimizer == "adam":
            adam = torch.optim.Adam(params, lr=lr)
            for _ in range(steps):
                adam.zero_grad()
                loss_fn().backward()
                adam.step()
            return steps
        raise ValueError(f"optimizer {optimizer!r}: choose 'lbfgs' or 'adam'")

    # --- files ----------------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the calibration (not the base model) as YAML, e.g. beside the model's ``model.yaml``."""
        inputs, outputs = self.terms()
        data = _CalibrationFile(format=FORMAT, inputs=inputs, outputs=outputs, report=self.report)
        path = Path(path)
        path.write_text(yaml.safe_dump(data.model_dump(mode="json"), sort_keys=False))
        return path

    @classmethod
    def load(cls, path: str | Path, base_model: MachineModel) -> CalibratedModel:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"calibration file {path} does not exist")
        try:
            data = _CalibrationFile.model_validate(yaml.safe_load(path.read_text()))
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None
        for kind, terms, known in (("inputs", data.inputs, base_model.input_names),
                                   ("outputs", data.outputs, base_model.output_names)):
            unknown = sorted(set(terms) - set(known))
            if unknown:
                raise ValueError(f"{path}: {kind} {unknown} are not channels of the base model ({known})")
        model = cls(
            base_model,
            input_offsets=[n for n, t in data.inputs.items() if t.fit_offset],
            input_scales=[n for n, t in data.inputs.items() if t.fit_scale],
            output_offsets=[n for n, t in data.outputs.items() if t.fit_offset],
            output_scales=[n for n, t in data.outputs.items() if t.fit_scale],
        )
        with torch.no_grad():
            for channels, terms, prefix, span in ((model.inputs, data.inputs, "_input", model._input_span),
                                                  (model.outputs, data.outputs, "_output", model._output_span)):
                for i, c in enumerate(channels):
                    if c.name in terms:
                        getattr(model, f"{prefix}_offset_raw")[i] = terms[c.name].offset / span[i]
                        getattr(model, f"{prefix}_scale_raw")[i] = terms[c.name].scale - 1.0
        model.report = data.report
        return model


def refit(
    model: MachineModel,
    x: torch.Tensor,
    y: torch.Tensor,
    output_names: Sequence[str],
    *,
    input_offsets: Iterable[str] | None = None,
    input_scales: Iterable[str] | None = None,
    output_offsets: Iterable[str] | None = None,
    output_scales: Iterable[str] | None = None,
    **fit: object,
) -> tuple[CalibratedModel, CalibrationReport]:
    """A fresh calibration of ``model``'s frozen base (any earlier calibration dropped) fitted to (x, y).

    ``x`` ``[n, n_inputs]`` and ``y`` ``[n, len(output_names)]`` as for :meth:`CalibratedModel.fit`, whose
    other settings (``loss``, ``l2``, ``steps``, ...) pass through ``fit``. Online recalibration during a
    run and the benchmarks' recalibrated arms both call this.
    """
    base = model.base if isinstance(model, CalibratedModel) else model
    calibrated = CalibratedModel(base, input_offsets, input_scales, output_offsets, output_scales)
    report = calibrated.fit(x, y, output_names=output_names, **fit)  # type: ignore[arg-type]
    return calibrated, report
