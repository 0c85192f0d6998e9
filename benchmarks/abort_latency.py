"""How fast ABORT acts: the simulated injector IOC and the daemon as processes over CA on loopback.

``python -m benchmarks.abort_latency [--aborts 20] [--seed 0]`` starts a 200-step run of a 3-quad
config (slow magnets, so aborts land in settles as well as in suggest() and measurements), ABORTs it
after a random delay, and reads from the run store when the first restore write went out and whether
any other write followed the ABORT. Prints the latencies and writes
benchmarks/results/abort-latency/results.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from benchmarks.output import default
from service.ca_server import free_port, loopback_env
from service.daemon.demo import _Process

PREFIX = "AB:"
QUAD = {"unit": "kG", "atol": 0.01, "rtol": 0.0, "max_travel": 1.5}
CONFIG = {
    "variables": [
        {"name": "QUAD:IN20:361:BCTRL", "low": -4.0, "high": -2.0, **QUAD},
        {"name": "QUAD:IN20:371:BCTRL", "low": 1.5, "high": 3.5, **QUAD},
        {"name": "QUAD:IN20:425:BCTRL", "low": -3.5, "high": -1.2, **QUAD},
    ],
    "objective": {"pvs": {"sx": "OTRS:IN20:571:XRMS", "sy": "OTRS:IN20:571:YRMS"},
                  "expression": "sqrt(sx**2 + sy**2) + abs(sx - sy)"},
    "prior": {"model": "injector", "weight": {"kind": "correlation", "w0": 0.2}},
    "initial": {"kind": "random", "n": 2, "seed": 0},
    "steps": 200,
    "settle": {"timeout": 30.0, "poll": 0.02},
}
OPERATOR = {"QUAD:IN20:361:BCTRL": -2.5, "QUAD:IN20:371:BCTRL": 2.4, "QUAD:IN20:425:BCTRL": -1.9}  # where runs start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aborts", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=default("abort-latency"), help="results folder")
    args = parser.parse_args(argv)
    ioc_port, daemon_port = free_port(), free_port()
    os.environ.update(loopback_env([ioc_port, daemon_port]))
    import epics

    from service.store import RunStore

    work = Path(tempfile.mkdtemp(prefix="heron-abort-"))
    (work / "configs").mkdir()
    (work / "configs" / "abort.yaml").write_text(yaml.safe_dump(CONFIG))
    env = dict(os.environ)
    ioc = _Process("IOC", [sys.executable, "-m", "ioc_sim", "--machine", "injector", "--slew", "0.3"],
                   {**env, "EPICS_CA_SERVER_PORT": str(ioc_port)}, work / "ioc.log")
    daemon = _Process("daemon", [sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", PREFIX,
                                 "--configs", str(work / "configs"), "--store", str(work / "runs.sqlite")],
                      {**env, "EPICS_CA_SERVER_PORT": str(daemon_port)}, work / "daemon.log")
    rng = np.random.default_rng(args.seed)
    rows: list[dict[str, Any]] = []
    try:
        ioc.wait_for("SIM:INJECTOR:TICK", 120)
        daemon.wait_for(PREFIX + "HEARTBEAT", 120)
        for pv, value in OPERATOR.items():
            epics.caput(pv, value, wait=True)
        store = RunStore(work / "runs.sqlite")
        for i in range(args.aborts):
            epics.caput(PREFIX + "CONFIG", "abort", wait=True)
            epics.caput(PREFIX + "CMD", "START", wait=True, timeout=60)
            delay = float(rng.uniform(0.5, 6.0))
            time.sleep(delay)
            t_abort = time.time()
            epics.caput(PREFIX + "CMD", "ABORT", wait=True)
            while epics.caget(PREFIX + "STATE", as_string=True, use_monitor=False) not in ("IDLE", "FAULT"):
                time.sleep(0.02)
            t_idle = time.time()
            time.sleep(0.3)
            run = store.run()
            after = [w for w in store.writes(run.id) if w.timestamp >= t_abort]
            restores = [w for w in after if "restore" in w.reason]
            first = restores[0].timestamp - t_abort if restores else None
            rows.append({"delay_s": delay, "first_restore_write_s": first, "idle_s": t_idle - t_abort,
                         "writes_after_abort_not_restore": len(after) - len(restores),
                         "evaluations": run.n_evaluations, "state": run.status})
            print(f"abort {i + 1:2d} after {delay:4.1f} s ({run.n_evaluations} evaluations): first restore write "
                  f"{rows[-1]['first_restore_write_s']:.3f} s, idle after {rows[-1]['idle_s']:.2f} s", flush=True)
    finally:
        daemon.stop()
        ioc.stop()
    latency = [float(r["first_restore_write_s"]) for r in rows if r["first_restore_write_s"] is not None]
    others = sum(int(r["writes_after_abort_not_restore"]) for r in rows)
    load = os.getloadavg()[0]
    summary = {"aborts": len(rows), "median_s": float(np.median(latency)), "max_s": float(np.max(latency)),
               "other_writes_after_abort": others, "load_average_1min": load}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    print(f"ABORT → first restore write: median {np.median(latency) * 1e3:.0f} ms, max {np.max(latency) * 1e3:.0f} ms "
          f"over {len(latency)} aborts; writes after an ABORT other than the restore: {others}; load {load:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
