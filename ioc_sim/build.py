"""Assemble an IOC from its parts: machine, model(s), mismatch, settings."""

from __future__ import annotations

import argparse
from pathlib import Path

from pydantic import ValidationError

from ioc_sim.machines import MACHINES, load_default, load_path
from ioc_sim.mismatch import Mismatch
from ioc_sim.plant import Plant, SimSettings
from ioc_sim.server import SimIoc, build_ioc


def build(
    machine: str,
    *,
    model: str | Path | None = None,
    trust_model: bool = False,
    species: str | None = None,
    mismatch: Mismatch | None = None,
    settings: SimSettings = SimSettings(),
    prefix: str = "",
    scan_rate: float = 10.0,
    tune_measured: bool = False,
) -> SimIoc:
    """The IOC of ``machine``. ``model`` replaces the default model (of ``species``, for AMIS).
    ``tune_measured`` serves the inputs the machine only measures as setpoints too."""
    spec = MACHINES[machine]
    if species is not None and species not in spec.species:
        raise ValueError(f"--species {species!r}: {machine} has species {list(spec.species) or 'none'}")
    if not scan_rate > 0:
        raise ValueError(f"--scan-rate must be positive, got {scan_rate}")
    species = species or (spec.species[0] if spec.species else None)
    chosen = load_path(spec, model, trust_model, species) if model else load_default(spec, species)
    species_models = {s: chosen if s == species else load_default(spec, s) for s in spec.species}
    plant = Plant(
        chosen,
        mismatch=mismatch,
        settings=settings,
        read_only_inputs=frozenset() if tune_measured else spec.read_only_inputs,
        beam_loss_outputs=spec.beam_loss_outputs,
    )
    return build_ioc(
        plant, spec, prefix=prefix, species=species, species_models=species_models, scan_period=1.0 / scan_rate
    )


_FLAGS = {"output_noise": "--noise", "readback_noise": "--readback-noise", "slew": "--slew"}


def build_ioc_from_args(args: argparse.Namespace) -> SimIoc:
    try:
        settings = SimSettings(
            output_noise=args.noise, readback_noise=args.readback_noise, slew=args.slew, seed=args.seed
        )
    except ValidationError as e:
        raise ValueError(
            "; ".join(f"{_FLAGS.get(str(err['loc'][0]), err['loc'][0])}: {err['msg']}" for err in e.errors())
        ) from None
    return build(
        args.machine,
        model=args.model,
        trust_model=args.trust_model,
        species=args.species,
        mismatch=Mismatch.from_yaml(args.mismatch) if args.mismatch else None,
        settings=settings,
        prefix=args.prefix,
        scan_rate=args.scan_rate,
        tune_measured=args.tune_measured,
    )
