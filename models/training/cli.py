"""`heron train injector|amis`: regenerate a machine's training data and shipped surrogates, seeded.

    heron train injector             # ~100k simulations + full model + 1/2/10-epoch variants
    heron train amis --seed 0        # engineer A's AMIS 14N surrogate and its variants
    heron train injector --quick --out /tmp/models   # seconds; for tests and smoke checks

Models go to models/shipped/<name>/ (or --out), with the accuracy table as markdown and JSON.
`heron train injector` takes about 3 minutes on one core (110k simulations, then 30 epochs), up to
13 minutes on a 2-core box shared with other jobs; a rerun reproduces the weights bit for bit.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("machine", choices=["injector", "amis"], help="which surrogates to train")
    parser.add_argument("--quick", action="store_true", help="tiny data and few epochs: seconds, poor models")
    parser.add_argument("--seed", type=int, default=0, help="seeds the data, the initial weights and the batches")
    parser.add_argument("--out", type=Path, default=None, help="directory for the model folders (default: models/shipped)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    import torch

    from models.io import SHIPPED_DIR

    torch.set_num_threads(1)  # the data loops are small-matrix work; more threads only contend
    out = args.out or SHIPPED_DIR
    progress = not args.no_progress
    if args.machine == "injector":
        from models.training.injector import InjectorTraining, train_injector

        config = InjectorTraining.quick(args.seed) if args.quick else InjectorTraining(seed=args.seed)
        report = train_injector(config, out, progress=progress)
        print(report.markdown())
        print(f"written under {out}: {', '.join(report.paths.values())}")
        return 0
    try:
        from models.amis.training import format_table, train_amis
    except ImportError as err:
        print(f"heron train amis: the AMIS training (models.amis.training.train_amis) is not available: {err}")
        return 2
    results = train_amis(out, seed=args.seed, quick=args.quick, progress=progress)
    print(format_table(results))
    print(f"written under {out}")
    return 0
