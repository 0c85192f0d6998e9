"""`heron train MACHINE`: regenerate a registry machine's training data and shipped surrogates, seeded.

    heron train injector             # ~100k simulations + full model + graded variants
    heron train amis --seed 0        # the AMIS 14N surrogate and its variants, judged on 16O
    heron train injector --quick --out /tmp/models   # seconds; for tests and smoke checks

Models go to ./heron-models/<name>/ (or --out), with the accuracy table as markdown and JSON.
`heron train injector` takes about 3 minutes on one core (110k simulations, then 30 epochs), up to
13 minutes on a 2-core box shared with other jobs; a rerun reproduces the weights bit for bit.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from models.registry import machines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    trainable = sorted(name for name, entry in machines().items() if entry.trainer)
    parser.add_argument("machine", choices=trainable, help="whose surrogates to train")
    parser.add_argument("--quick", action="store_true", help="tiny data and few epochs: seconds, poor models")
    parser.add_argument("--seed", type=int, default=0, help="seeds the data, the initial weights and the batches")
    parser.add_argument(
        "--out", type=Path, default=Path("heron-models"),
        help="directory for the model folders (default ./heron-models; the shipped models are read-only data: "
             "--out models/shipped in a checkout regenerates them)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    import torch

    from models.registry import machine

    torch.set_num_threads(1)  # the data loops are small-matrix work; more threads only contend
    out = args.out
    print(machine(args.machine).train(out, seed=args.seed, quick=args.quick, progress=not args.no_progress))
    print(f"written under {out}")
    return 0
