"""A re-run campaign against its runs at an earlier commit: run i against run i, arm by arm.

The runs share their seeds (initial points, noise, engine seed), so where an engine change left an
arm alone its runs repeat to the digit, and elsewhere the pairs say what the change did. Per arm, at
the campaign's last step: how many runs the re-run beats its earlier twin in, how many it loses, and
the paired Wilcoxon p; then every changed arm pooled, with a sign test.

    python -m benchmarks.campaign.against REV SCENARIO [SCENARIO ...]   # folders under benchmarks/results
"""

from __future__ import annotations

import argparse
import gzip
import json
import subprocess
from pathlib import Path
from typing import Any

from benchmarks.campaign.report import load_campaign
from benchmarks.campaign.stats import compare
from benchmarks.output import COMMITTED


def _curve_key(doc: dict[str, Any]) -> str:
    return "best_feasible" if "best_feasible" in doc["runs"][0] else "best"


def _maximize(doc: dict[str, Any], key: str) -> bool:
    """Read from the curves: a running best rises when the objective is maximized (None: nothing
    feasible yet)."""
    curves = ([v for v in r[key] if v is not None] for r in doc["runs"])
    return any(c[-1] > c[0] for c in curves if c)


def against(new: dict[str, Any], old: dict[str, Any]) -> list[dict[str, Any]]:
    """Per arm of `new`, its runs at the last step against `old`'s runs of the same arm and run index."""
    key = _curve_key(new)
    maximize = _maximize(new, key)
    earlier = {(r["arm"], r["run"]): r for r in old["runs"]}
    rows = []
    for arm in dict.fromkeys(r["arm"] for r in new["runs"]):
        pairs = [(r[key][-1], earlier[arm, r["run"]][key][-1]) for r in new["runs"]
                 if r["arm"] == arm and (arm, r["run"]) in earlier]
        pairs = [(a, b) for a, b in pairs if a is not None and b is not None]  # no feasible point yet
        if not pairs:
            continue
        worse = sum((a < b) if maximize else (a > b) for a, b in pairs)
        result = compare([a for a, _ in pairs], [b for _, b in pairs], maximize)
        rows.append({"arm": arm, "step": len(new["runs"][0][key]) - 1, **result, "worse": worse})
    return rows


def _committed(rev: str, folder: Path) -> dict[str, Any]:
    root = COMMITTED.parent.parent
    for name in ("results.json", "results.json.gz"):
        path = (folder / name).relative_to(root).as_posix()
        shown = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=root, capture_output=True)
        if shown.returncode == 0:
            return json.loads(gzip.decompress(shown.stdout) if name.endswith(".gz") else shown.stdout)
    raise FileNotFoundError(f"no results.json in {folder.name} at {rev}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rev", help="the earlier commit")
    parser.add_argument("scenarios", nargs="+", help="campaign folders under benchmarks/results")
    args = parser.parse_args(argv)
    better = worse = 0
    for name in args.scenarios:
        for row in against(load_campaign(COMMITTED / name), _committed(args.rev, COMMITTED / name)):
            if row["tied"] == row["n"]:
                print(f"{name:26} {row['arm']:45} unchanged ({row['n']} runs repeat)")
                continue
            better, worse = better + row["better"], worse + row["worse"]
            p = "–" if row["p_wilcoxon"] is None else f"{row['p_wilcoxon']:.2g}"  # one run: no test
            print(f"{name:26} {row['arm']:45} step {row['step']}: better in {row['better']}, worse in "
                  f"{row['worse']}, tied {row['tied']} of {row['n']}; paired Wilcoxon p = {p}")
    if better + worse:
        from scipy.stats import binomtest

        print(f"changed arms pooled: better in {better}, worse in {worse} runs; sign test p = "
              f"{binomtest(better, better + worse).pvalue:.2g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
