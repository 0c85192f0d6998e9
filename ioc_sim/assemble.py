"""Assemble a simulated IOC from its parts: the registry's machine, its model(s), mismatch, settings."""

from __future__ import annotations

import argparse
from pathlib import Path

from pydantic import ValidationError

from ioc_sim.server import SimIoc, make_ioc
from models.mismatch import Mismatch
from models.registry import MachineEntry
from models.registry import machine as registry_machine
from service.machine.sim import SimMachine, SimSettings

# A model served alone (--model without --machine): no measured-only inputs, beam-loss outputs or species.
MODEL_ONLY = "model"


def assemble(
    machine: str | None,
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
    """The IOC of ``machine``. ``model`` replaces the default model (of ``species``, for AMIS); with no
    machine, ``model`` is served alone, its controls under SIM:MODEL:. ``tune_measured`` serves the
    inputs the machine only measures as setpoints too."""
    if machine is None:
        if model is None:
            raise ValueError("give a machine, or a model to serve alone")
        entry = MachineEntry(name=MODEL_ONLY, simulator="")  # never simulated: the model file is served
    else:
        entry = registry_machine(machine)
    species = entry.check_species(species)
    if not scan_rate > 0:
        raise ValueError(f"--scan-rate must be positive, got {scan_rate}")
    chosen = entry.served_model(model, trust_model, species)
    species_models = {s: chosen if s == species else entry.served_model(species=s) for s in entry.species}
    simulated = SimMachine(
        chosen,
        mismatch=mismatch,
        settings=settings,
        read_only_inputs=frozenset() if tune_measured else entry.read_only_inputs,
        beam_loss_outputs=entry.beam_loss_outputs,
    )
    return make_ioc(
        simulated, entry, prefix=prefix, species=species, species_models=species_models, scan_period=1.0 / scan_rate
    )


_FLAGS = {"output_noise": "--noise", "readback_noise": "--readback-noise", "slew": "--slew"}


def ioc_from_args(args: argparse.Namespace) -> SimIoc:
    try:
        settings = SimSettings(
            output_noise=args.noise, readback_noise=args.readback_noise, slew=args.slew, seed=args.seed
        )
    except ValidationError as e:
        raise ValueError(
            "; ".join(f"{_FLAGS.get(str(err['loc'][0]), err['loc'][0])}: {err['msg']}" for err in e.errors())
        ) from None
    return assemble(
        args.machine,
        model=args.model,
        trust_model=args.trust_model,
        species=args.species,
        mismatch=Mismatch.load(args.mismatch) if args.mismatch else None,
        settings=settings,
        prefix=args.prefix,
        scan_rate=args.scan_rate,
        tune_measured=args.tune_measured,
    )
