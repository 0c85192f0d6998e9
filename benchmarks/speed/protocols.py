"""The machine's cost per step over PV Access beside Channel Access, in one benchmark run.

One simulated injector IOC serves its PVs over both protocols (``heron sim-ioc --protocols ca,pva
--slew 5``), and ``heron serve`` runs the shipped injector_9d config against it, alternately as shipped
(every PV over CA) and with every PV named ``pva://`` (the 9 setpoints, their readbacks by Heron's
naming, the two beam sizes): --repeats runs of each, CA first. Per step the run store has the write
(puts with completion and their read-back), the settle wait (the IOC's readbacks slewing at 5 units/s,
the same physics over both), the measurement (3 shots of the objective and the readbacks) and the
daemon's remaining overhead; the engine's suggest() is the same work over both and is shown apart.

    python -m benchmarks.speed.protocols [--steps 8] [--repeats 2]
    python -m benchmarks.speed.protocols --replot
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path
from typing import Any

import yaml

from benchmarks.speed import common
from benchmarks.speed.daemon import bench_config, injector_ioc, one_run
from service.ca_server import free_port, loopback_pva_env

OUT = common.RESULTS / "protocols.json"
PARTS = ("write", "settle", "measure")


def over_pva(config_text: str) -> str:
    """The config with every PV it names over PV Access."""
    config = yaml.safe_load(config_text)
    for v in config["variables"]:
        v["setpoint"] = "pva://" + v.get("setpoint", v["name"])
    config["objective"]["pvs"] = {k: "pva://" + pv for k, pv in config["objective"]["pvs"].items()}
    return yaml.safe_dump(config, sort_keys=False)


def summary(rows: list[dict[str, Any]], protocol: str) -> dict[str, float]:
    """Medians over every step of the protocol's runs, in ms."""
    mine = [r for r in rows if r["protocol"] == protocol]
    out = {part: 1e3 * statistics.median(t for r in mine for t in r["machine_s"][part]) for part in PARTS}
    out["overhead"] = 1e3 * statistics.median(t for r in mine for t in r["overhead_s"])
    out["suggest"] = 1e3 * statistics.median(t for r in mine for t in r["suggest_s"])
    out["steps"] = sum(r["steps"] for r in mine)
    return out


def table(results: dict) -> str:
    rows = results["rows"]
    lines = ["| protocol | runs | steps | write | settle | measure | write + measure | other overhead | suggest() |",
             "|---|---|---|---|---|---|---|---|---|"]
    medians = {p: summary(rows, p) for p in ("ca", "pva")}
    for p, m in medians.items():
        lines.append(f"| {p} | {sum(r['protocol'] == p for r in rows)} | {m['steps']} | {m['write']:.1f} ms | "
                     f"{m['settle']:.0f} ms | {m['measure']:.1f} ms | {m['write'] + m['measure']:.1f} ms | "
                     f"{m['overhead']:.1f} ms | {m['suggest']:.0f} ms |")
    ca, pva = medians["ca"], medians["pva"]
    lines.append(f"\nPV Access − Channel Access per step (medians): write {pva['write'] - ca['write']:+.1f} ms, "
                 f"measure {pva['measure'] - ca['measure']:+.1f} ms, other overhead "
                 f"{pva['overhead'] - ca['overhead']:+.1f} ms. Load {results['meta']['load_before']:.1f}–"
                 f"{results['meta']['load_after']:.1f}; every run {', '.join(sorted({r['state'] for r in rows}))}.")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    fig, ax = common.subplots(figsize=(7, 4))
    for i, part in enumerate((*PARTS[:1], PARTS[2])):
        data = [[1e3 * t for r in results["rows"] if r["protocol"] == p for t in r["machine_s"][part]]
                for p in ("ca", "pva")]
        ax.boxplot(data, positions=[3 * i, 3 * i + 1], widths=0.8, tick_labels=[f"{part}\nCA", f"{part}\nPVA"])
    ax.set(ylabel="per step, ms", title="injector_9d in `heron serve`: the machine over CA and over PVA")
    ax.grid(True, alpha=0.3)
    common.save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2, help="runs per protocol, alternating (default 2)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--replot", action="store_true")
    args = parser.parse_args(argv)
    if args.replot:
        results = json.loads(args.out.read_text())
    else:
        load_before = common.load()
        configs = {"ca": bench_config(args.steps), "pva": over_pva(bench_config(args.steps))}
        rows = []
        with (injector_ioc("--protocols", "ca,pva", env=loopback_pva_env(free_port())) as ports,
              tempfile.TemporaryDirectory() as workdir):
            for k in range(args.repeats):
                for protocol, config in configs.items():
                    row = one_run("process", 0, 0.0, args.steps, ports, Path(workdir), config=config,
                                  label=f"-{protocol}-{k}")
                    rows.append({**row, "protocol": protocol})
        results = {"meta": {**common.machine(), "steps": args.steps, "repeats": args.repeats,
                            "load_before": load_before, "load_after": common.load()}, "rows": rows}
        common.save(results, args.out)
    common.report(results, args.out, plot, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
