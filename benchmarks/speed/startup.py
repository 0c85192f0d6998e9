"""Seconds from launching a Heron server to its first answered PV: `heron sim-ioc --machine injector`
(SIM:INJECTOR:TICK) and `heron serve --machine sim:injector` (HERON:HEARTBEAT).

A probe process (caproto's sync client, its own import time included) polls the PV every 20 ms.
Median over --repeats launches; the load average is recorded with each.

    python -m benchmarks.speed.startup [--repeats 3] [--root PATH]   # --root: another checkout, to compare
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.speed import common
from service.ca_server import free_port, loopback_env

OUT = common.RESULTS / "startup.json"
SERVERS = {
    "sim-ioc": (["-m", "ioc_sim", "--machine", "injector"], "SIM:INJECTOR:TICK"),
    "serve": (["-m", "service.cli", "serve", "--machine", "sim:injector", "--configs", "{configs}",
               "--store", "{store}"], "HERON:HEARTBEAT"),
}
TIMEOUT_S = 300.0  # a server that runs but never answers
PROBE = """
import sys, time
from caproto.sync.client import read
while True:
    try:
        read(sys.argv[1], timeout=0.1, repeater=False)
        break
    except Exception:
        time.sleep(0.02)
"""


def first_pv_s(server: str, root: Path) -> float:
    port = free_port()
    ca = {"EPICS_CA_SERVER_PORT": str(port), **loopback_env([port])}
    args, pv = SERVERS[server]
    with tempfile.TemporaryDirectory() as tmp:
        configs = root / "service" / "share" / "configs"  # the checkout's own example configs
        argv = [sys.executable, *(a.format(store=Path(tmp) / "runs.sqlite", configs=configs) for a in args)]
        env = {**os.environ, **ca, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
        t0 = time.perf_counter()
        log = Path(tmp) / "server.log"
        with log.open("w") as out:
            process = subprocess.Popen(argv, env=env, cwd=root, stdout=out, stderr=subprocess.STDOUT)
        probe = subprocess.Popen([sys.executable, "-c", PROBE, pv], env={**os.environ, **ca})
        try:
            while probe.poll() is None:
                if process.poll() is not None:  # a server that refused to start must not be waited for
                    raise RuntimeError(f"{server} exited with {process.returncode} before answering {pv}:\n"
                                       f"{log.read_text()[-2000:]}")
                if time.perf_counter() - t0 > TIMEOUT_S:
                    raise TimeoutError(f"{server} did not answer {pv} within {TIMEOUT_S:.0f} s:\n"
                                       f"{log.read_text()[-2000:]}")
                time.sleep(0.01)
            return time.perf_counter() - t0
        finally:
            probe.kill()
            probe.wait()
            process.terminate()
            process.wait(60)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--root", type=Path, default=common.ROOT, help="the checkout whose servers are started")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    rows: list[dict] = []
    for server in SERVERS:
        runs: list[dict[str, float]] = []
        for _ in range(args.repeats):
            load = common.load()
            runs.append({"s": first_pv_s(server, args.root.resolve()), "load": load})
            print(f"{server}: first PV after {runs[-1]['s']:.2f} s (load {load:.2f})", flush=True)
        rows.append({"server": server, "median_s": statistics.median(r["s"] for r in runs), "runs": runs})
    results = {"meta": {**common.machine(), "root": str(args.root)}, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    for r in rows:
        loads = [x["load"] for x in r["runs"]]
        print(f"| {r['server']} | {r['median_s']:.2f} s | {min(loads):.1f}–{max(loads):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
