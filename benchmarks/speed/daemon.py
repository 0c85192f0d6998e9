"""The daemon under read load: its step overhead, the engine's time and HEARTBEAT, with and without
4 reader clients, with the engine in its own process (the default) and inline.

The simulated injector IOC (``heron sim-ioc --machine injector --slew 5``) and ``heron serve`` run as
subprocesses on free loopback ports; a run of service/share/configs/injector_9d.yaml (the shipped prior, its
weight policy and max-travel box; --steps steps) is started over Channel Access. With load on, 4
reader processes get 20 of the daemon's PVs in a loop, as fast as the daemon answers, for the whole
run. Per step the run store has the engine's suggest() time and the rest of the step; the
benchmark process monitors HEARTBEAT and reports its largest gap while the run goes.

    python -m benchmarks.speed.daemon [--steps 8] [--modes process inline]
    python -m benchmarks.speed.daemon --replot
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
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from benchmarks.speed import common
from service.ca_server import free_port, loopback_env

OUT = common.RESULTS / "daemon.json"
PREFIX = "HB:"
READ_PVS = [f"{PREFIX}{p}" for p in (
    "STATE", "MSG", "STEP", "MAX_STEPS", "OBJ", "OBJ_BEST", "VAR_NAMES", "VAR_VALUES", "VAR_BEST", "VAR_INITIAL",
    "PRIOR_W", "PRIOR_R", "PRIOR_MAE", "STEP_TIME", "RUN_ID", "HEARTBEAT", "CMD_SEQ", "CONFIG", "DRY_RUN", "CMD",
)]
READER = """
import os, sys, time, epics
stop, rate = sys.argv[1], float(sys.argv[2])
pvs = [epics.PV(n, auto_monitor=False) for n in sys.argv[3:]]
for pv in pvs:
    pv.wait_for_connection(10)
n, t0 = 0, time.monotonic()
while not os.path.exists(stop):
    for pv in pvs:
        pv.get(use_monitor=False, timeout=5)
        n += 1
        ahead = n / rate - (time.monotonic() - t0)
        if ahead > 0:
            time.sleep(ahead)
print(n)
"""


def _ca_env(ports: list[int]) -> dict[str, str]:
    return {**loopback_env(ports), "OMP_NUM_THREADS": "1", "PYTHONPATH": str(common.ROOT)}


@contextmanager
def injector_ioc(*flags: str, env: Mapping[str, str] | None = None) -> Iterator[tuple[int, int]]:
    """The simulated injector IOC (`--slew 5` and `flags`) on a free port while the block runs: (its port,
    a free port for the daemon). `env` joins this process's environment first, for every client here."""
    ioc_port, daemon_port = free_port(), free_port()
    os.environ.update({**_ca_env([ioc_port, daemon_port]), **(env or {})})  # before pyepics reads it
    ioc_env = {**os.environ, "EPICS_CA_SERVER_PORT": str(ioc_port), "EPICS_PVAS_SERVER_PORT": str(free_port())}
    ioc = subprocess.Popen([sys.executable, "-m", "ioc_sim", "--machine", "injector", "--slew", "5", *flags],
                           env=ioc_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        import epics

        if not epics.PV("SIM:INJECTOR:TICK").wait_for_connection(120):
            raise RuntimeError("the simulated IOC did not answer within 120 s")
        yield ioc_port, daemon_port
    finally:
        ioc.terminate()
        ioc.wait(30)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_config(steps: int) -> str:
    """The shipped injector_9d config, `steps` steps."""
    return common.example_config("injector_9d").read_text().replace("steps: 20", f"steps: {steps}")


def one_run(
    mode: str, readers: int, rate: float, steps: int, ports: tuple[int, int], workdir: Path,
    config: str | None = None, label: str = "",
) -> dict[str, Any]:
    """One daemon run of `config` (default: bench_config(steps)); `label` keeps its files apart from others'."""
    import epics

    from service.store import RunStore

    ioc_port, daemon_port = ports
    env = {**os.environ, **_ca_env([ioc_port, daemon_port])}
    name = f"{mode}-{readers}{label}"
    configs = workdir / f"configs-{name}"
    configs.mkdir()
    (configs / "bench.yaml").write_text(config or bench_config(steps))
    store = workdir / f"runs-{name}.sqlite"
    daemon = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "--log-level", "WARNING", "serve", "--prefix", PREFIX,
         "--configs", str(configs), "--store", str(store), "--engine", mode],
        env={**env, "EPICS_CA_SERVER_PORT": str(daemon_port)}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    stop = workdir / f"stop-{name}"
    beats: list[tuple[float, int]] = []
    procs: list[subprocess.Popen] = []
    try:
        heartbeat = epics.PV(f"{PREFIX}HEARTBEAT", auto_monitor=True)
        if not heartbeat.wait_for_connection(120):
            raise RuntimeError("the daemon did not serve HEARTBEAT within 120 s")
        heartbeat.add_callback(lambda value=None, **kw: beats.append((time.monotonic(), int(value))))
        time.sleep(5.0)  # let the engine's worker finish its imports, as a daemon that has been up a while
        procs = [subprocess.Popen([sys.executable, "-c", READER, str(stop), str(rate), *READ_PVS], env=env,
                                  stdout=subprocess.PIPE, text=True) for _ in range(readers)]
        time.sleep(1.0 if readers else 0.0)
        load_before = common.load()
        epics.caput(f"{PREFIX}CONFIG", "bench", wait=True)
        cpu0 = _cpu_s(daemon.pid)
        t0 = time.monotonic()
        epics.caput(f"{PREFIX}CMD", "START", wait=True)
        state = epics.PV(f"{PREFIX}STATE", auto_monitor=False)
        ended = ("DONE", "FAULT", "IDLE")
        while state.get(as_string=True, use_monitor=False) not in ended or time.monotonic() - t0 < 2:
            time.sleep(0.2)
            if time.monotonic() - t0 > 900:
                raise RuntimeError("the run did not end within 900 s")
        t1 = time.monotonic()
        daemon_cpu = _cpu_s(daemon.pid) - cpu0  # the daemon's own process: CA server and run loop
        final_state = state.get(as_string=True, use_monitor=False)
        stop.touch()
        gets = [int(p.communicate(timeout=60)[0] or 0) for p in procs]
    finally:
        stop.touch()
        for p in procs:
            p.kill()
        daemon.terminate()
        daemon.wait(60)
    runs = RunStore(store)
    evaluations = [e for e in runs.evaluations(runs.run().id) if e.kind == "step"]
    timings = [e.timings for e in evaluations]
    during = [b for b in beats if t0 <= b[0] <= t1]
    gaps = [b[0] - a[0] for a, b in zip(during, during[1:])]
    rate = (during[-1][1] - during[0][1]) / (during[-1][0] - during[0][0]) if len(during) > 1 else float("nan")
    row = {
        "engine": mode, "readers": readers, "state": final_state, "steps": len(timings),
        "suggest_s": [t["suggest"] for t in timings],
        "machine_s": {k: [t[k] for t in timings] for k in ("write", "settle", "measure")},
        "overhead_s": [t["total"] - t["suggest"] - t["settle"] - t["measure"] - t["write"] for t in timings],
        "median_suggest_s": statistics.median(t["suggest"] for t in timings),
        "median_overhead_s": statistics.median(t["total"] - t["suggest"] - t["settle"] - t["measure"] - t["write"]
                                               for t in timings),
        "heartbeat_rate_hz": rate, "heartbeat_max_gap_s": max(gaps, default=float("nan")),
        "reader_gets": gets, "reader_gets_per_s": sum(gets) / (t1 - t0), "run_s": t1 - t0,
        "daemon_cpu_s": daemon_cpu, "reader_rate_per_client": rate,
        "load_before": load_before, "load_after": common.load(),
    }
    print(f"{mode:8} readers {readers}: suggest median {row['median_suggest_s']:.2f} s, overhead "
          f"{row['median_overhead_s'] * 1e3:.0f} ms, HEARTBEAT {rate:.2f} Hz "
          f"(max gap {row['heartbeat_max_gap_s']:.2f} s), "
          f"{row['reader_gets_per_s']:.0f} gets/s, {final_state}, load {load_before:.1f}-{row['load_after']:.1f}",
          flush=True)
    return row


def table(results: dict) -> str:
    lines = ["| engine | readers | suggest (median) | step overhead (median) | HEARTBEAT rate | largest gap | "
             "reader gets/s | daemon CPU | load |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        lines.append(
            f"| {r['engine']} | {r['readers']} | {r['median_suggest_s']:.2f} s | "
            f"{r['median_overhead_s'] * 1e3:.0f} ms | "
            f"{r['heartbeat_rate_hz']:.2f} Hz | {r['heartbeat_max_gap_s']:.2f} s | {r['reader_gets_per_s']:.0f} | "
            f"{r['daemon_cpu_s']:.1f} s in {r['run_s']:.0f} s | {r['load_before']:.1f}–{r['load_after']:.1f} |"
        )
    for mode in dict.fromkeys(r["engine"] for r in results["rows"]):
        pair = {r["readers"]: r for r in results["rows"] if r["engine"] == mode}
        if 0 in pair and len(pair) > 1:
            loaded = max(k for k in pair)
            lines.append(f"\n{mode}: suggest() with {loaded} readers / without: "
                         f"{pair[loaded]['median_suggest_s'] / pair[0]['median_suggest_s']:.2f}x")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    fig, ax = common.subplots(figsize=(7, 4))
    for i, r in enumerate(results["rows"]):
        label = f"{r['engine']}, {r['readers']} readers"
        ax.plot(range(1, len(r["suggest_s"]) + 1), r["suggest_s"], marker="o", label=label, color=f"C{i}")
    ax.set(xlabel="step", ylabel="suggest() in the daemon, s", yscale="log",
           title="injector_9d in `heron serve`, with and without 4 CA reader clients")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    common.save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--modes", nargs="+", default=["process", "inline"], choices=["process", "inline"])
    parser.add_argument("--readers", type=int, default=4)
    parser.add_argument("--rate", type=float, default=100.0,
                        help="gets per second per reader (default 100: a busy display of 20 PVs at 5 Hz)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--replot", action="store_true")
    args = parser.parse_args(argv)
    if args.replot:
        results = json.loads(args.out.read_text())
    else:
        with injector_ioc() as ports, tempfile.TemporaryDirectory() as workdir:
            rows = [one_run(mode, readers, args.rate, args.steps, ports, Path(workdir))
                    for mode in args.modes for readers in (0, args.readers)]
        results = {"meta": {**common.machine(), "steps": args.steps}, "rows": rows}
        common.save(results, args.out)
    common.report(results, args.out, plot, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
