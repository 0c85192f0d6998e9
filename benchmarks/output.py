"""Where benchmarks write, and where the committed results lie.

A benchmark never writes into the installed package: by default it writes under ./heron-results in
the working directory. A checkout's committed results change only when --out names them
(`--out benchmarks/results` for `heron bench`, `--out benchmarks/results/NAME` for a script).
"""

from __future__ import annotations

from pathlib import Path

COMMITTED = Path(__file__).resolve().parent / "results"  # read-only here: the README's tables and figures
WORKING = Path("heron-results")  # relative: the working directory of the command


def default(name: str) -> Path:
    """A benchmark's default results folder."""
    return WORKING / name
