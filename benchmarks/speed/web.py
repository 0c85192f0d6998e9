"""The web view's answer times with a store of many runs: `heron web` as a subprocess over a store of
--runs runs of --evaluations evaluations each (the 9-D injector config, 2 constraints), timed from this
process over loopback.

Pages timed: the history (every run in one table), one run's page, its evaluations table (what a live
page fetches per evaluation), its state, its Xopt CSV, and its two figures (drawn per request).

    python -m benchmarks.speed.web [--runs 1000] [--evaluations 30] [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import yaml

from benchmarks.speed import common
from service.ca_server import free_port
from service.site_files import example_config
from service.store import Evaluation, RunStore

OUT = common.RESULTS / "web.json"
PAGES = ("/", "/runs/{id}", "/runs/{id}/table", "/runs/{id}/state", "/runs/{id}/xopt.csv",
         "/runs/{id}/plot.png", "/runs/{id}/variables.png")


def fill(store: RunStore, runs: int, evaluations: int) -> str:
    """`runs` finished runs of the shipped constrained injector config; the id of the last."""
    config_yaml = example_config("injector_9d_constrained").read_text()
    config = yaml.safe_load(config_yaml)
    names = [v["name"] for v in config["variables"]]
    rng = random.Random(0)
    run_id = ""
    for i in range(runs):
        run_id = store.create_run("injector_9d_constrained", config_yaml)
        for idx in range(evaluations):
            y = rng.uniform(0.2, 3.0)
            held = rng.random() > 0.3
            store.add_evaluation(run_id, Evaluation(
                idx=idx, step=max(idx - 2, 0), kind="initial" if idx < 3 else "step",
                x={n: rng.uniform(v["low"], v["high"]) for n, v in zip(names, config["variables"], strict=True)},
                objective=y, observed=True, prior_prediction=y * rng.uniform(0.8, 1.2), prior_w=0.6, prior_r=0.8,
                prior_mae=0.1, constraints={"emit_x": rng.uniform(0.5, 1.5)}, held={"emit_x": held}))
        store.set_status(run_id, "done", f"run {run_id} done after {evaluations - 3} steps", ended=True)
        if (i + 1) % 100 == 0:
            print(f"{i + 1} runs stored", flush=True)
    return run_id


def timed(url: str, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with urllib.request.urlopen(url, timeout=30) as response:
            response.read()
        out.append(time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--evaluations", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    meta = common.machine()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "runs.sqlite"
        store = RunStore(path)
        t0 = time.perf_counter()
        run_id = fill(store, args.runs, args.evaluations)
        store.close()
        print(f"store: {args.runs} runs × {args.evaluations} evaluations in {time.perf_counter() - t0:.0f} s, "
              f"{path.stat().st_size / 2**20:.1f} MiB", flush=True)
        port = free_port()
        server = subprocess.Popen([sys.executable, "-m", "service.cli", "web", "--store", str(path),
                                   "--listen", f"127.0.0.1:{port}"], stdout=subprocess.DEVNULL)
        base = f"http://127.0.0.1:{port}"
        try:
            for _ in range(300):
                try:
                    urllib.request.urlopen(base + "/runs/" + run_id + "/state", timeout=1).read()
                    break
                except OSError:
                    time.sleep(0.2)
            rows: list[dict[str, Any]] = []
            for page in PAGES:
                url = base + page.format(id=run_id)
                timed(url, 2)  # warm: the first figure imports matplotlib
                load = common.load()
                seconds = timed(url, args.repeats)
                rows.append({"page": page, "median_s": statistics.median(seconds), "max_s": max(seconds),
                             "load": load, "seconds": seconds})
                print(f"| `{page}` | {1e3 * rows[-1]['median_s']:.0f} ms | {1e3 * max(seconds):.0f} ms | {load:.1f} |",
                      flush=True)
        finally:
            server.terminate()
            server.wait(10)
    results = {"meta": {**meta, "runs": args.runs, "evaluations": args.evaluations, "repeats": args.repeats},
               "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"→ {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
