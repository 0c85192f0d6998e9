"""The injector simulator's landscape beside the published surrogate's.

For the paper's three boxes it draws uniform settings (20,000 per box by default, the reference's count)
and tabulates the quantiles of f = √(σx² + σy²) + |σx − σy| (mm), with the sanity figures: the sizes and
emittances at the defaults, the solenoid scan's emittance minimum, the share of samples with both sizes
in 0.05–5 mm, the best f of the 9-variable box by gradient descent, and the time of a 2000-setting batch.

    python -m benchmarks.injector_landscape [--samples 20000] [--seed 0] [--starts 64] [--ablation-samples 2000]

It also runs the simulator with one physics choice changed at a time (on fewer samples, no best-f
search), widens the 9-variable box into the 11 one group of inputs at a time, and compares the
cathode-to-L0A envelope with the public IMPACT-T run (models.injector.impact_check).
Writes benchmarks/results/injector-landscape/{results.json, table.md, landscape.png}.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import torch
from tqdm.auto import tqdm

from benchmarks.output import default
from models.injector import InjectorSimulator
from models.injector.channels import INJECTOR_INPUTS, SOLENOID, objective_mm
from models.injector.impact_check import (
    IMPACT_T_ENVELOPE,
    IMPACT_T_SIGMA_Z_UM,
    envelope,
)
from models.injector.landscape import (
    BOXES,
    QUANTILES,
    REFERENCE,
    REFERENCE_DEFAULT_SIZES_UM,
    best_of_box,
    box_inputs,
    landscape,
)
from models.injector.physics_fit import within
from models.injector.simulator import Gun, Lattice
from models.training.data import simulate

RESULTS = default("injector-landscape")
BOX_LABELS = {9: "9 (experiment ranges)", 11: "11 (full ranges, laser at defaults)", 13: "13 (paper's ranges)"}
# the defaults before the joint fit (models.injector.physics_fit): the public facts' MTE, cut and gun, and no pipe
EARLIER_LATTICE = Lattice(solenoid_flat=0.085, beam_pipe_radius=None)
EARLIER_GUN = Gun(crest_energy_mev=6.0, launch_phase_deg=30.0, mte_ev=0.414, laser_cutoff_sigmas=1.5)
# one physics choice changed at a time: label → simulator arguments
ABLATIONS: dict[str, dict] = {
    "SOL1 cos² (no flat part)": {"lattice": Lattice(solenoid_flat=0.0)},
    "SOL1 flat 30 % (the IMPACT-T envelope's)": {"lattice": Lattice(solenoid_flat=0.3)},
    "gun crest 6.0 MeV": {"gun": Gun(crest_energy_mev=6.0)},
    "launched at 30°": {"gun": Gun(launch_phase_deg=30.0)},
    "MTE 0.414 eV (the reference's)": {"gun": Gun(mte_ev=0.414)},
    "laser cut at 1.5 σ (the IMPACT-T input's)": {"gun": Gun(laser_cutoff_sigmas=1.5)},
    "R_DIST as the rms spot (no cut)": {"gun": Gun(laser_cutoff_sigmas=30.0)},
    "pipe at the irises' 11.6 mm": {"lattice": Lattice(beam_pipe_radius=0.0116)},
    "no pipe": {"lattice": Lattice(beam_pipe_radius=None)},
    "flat-top pulse (no Tukey taper)": {"gun": Gun(tukey_ratio=0.0)},
    "no longitudinal space charge": {"gun": Gun(emitted_beyond_m=1e9)},
    "no apertures (nor pipe)": {"apertures": False},
    "no space charge": {"space_charge": False},
    "the defaults before the fit (SOL1 flat 8.5 %, 6.0 MeV, 30°, 0.414 eV, 1.5 σ, no pipe)": {
        "lattice": EARLIER_LATTICE, "gun": EARLIER_GUN},
}
INPUT_LOW = {c.name: c.low for c in INJECTOR_INPUTS}
INPUT_HIGH = {c.name: c.high for c in INJECTOR_INPUTS}
_FULL = {name: BOXES[11][name] for name in BOXES[9]}  # the nine at their full ranges, as the 11-box has them
# From the 9-variable box to the 11, one group of inputs widened at a time: where the tail comes from
WIDENING: dict[str, dict[str, tuple[float, float]]] = {
    "9 (experiment ranges)": BOXES[9],
    "the 8 magnets besides SOL1 at their full ranges": {**_FULL, SOLENOID: BOXES[9][SOLENOID]},
    "and SOL1 at its full range": _FULL,
    "and both cavity phases: the 11-box": BOXES[11],
    "the 11-box with SOL1 at the 9-box's 0.479–0.481": {**BOXES[11], SOLENOID: BOXES[9][SOLENOID]},
}


def measure(sim: InjectorSimulator, samples: int, seed: int, starts: int, progress: bool = True) -> dict:
    """The landscape and sanity figures of ``sim``; ``starts`` = 0 skips the best-f search and the timing."""
    clock = time.perf_counter()
    with torch.no_grad():
        y = sim(sim.defaults()[None])[0]
    defaults = {"sigma_x_um": float(y[0]), "sigma_y_um": float(y[1]), "sigma_z_m": float(y[2]),
                "emit_x_um": float(y[3]) * 1e6, "emit_y_um": float(y[4]) * 1e6}
    scan = torch.linspace(INPUT_LOW[SOLENOID], INPUT_HIGH[SOLENOID], 25, dtype=torch.float64)
    x = sim.defaults().repeat(len(scan), 1)
    x[:, sim.input_names.index(SOLENOID)] = scan
    with torch.no_grad():
        ys = sim(x)
    emit = ys[:, 3]
    i = int(emit.argmin())
    solenoid = {"scan_kgm": scan.tolist(), "emit_x_um": (emit * 1e6).tolist(), "f_mm": objective_mm(ys).tolist(),
                "minimum_kgm": float(scan[i]), "minimum_emit_um": float(emit[i]) * 1e6}
    boxes, samples_f = {}, {}
    for box in tqdm(BOXES, desc="boxes", unit="box", disable=not progress):
        ys = simulate(sim, box_inputs(box, samples, seed), progress=False)
        f = objective_mm(ys)
        table: dict[str, float | list[float]] = {key: float(torch.quantile(f, q)) for key, q in QUANTILES.items()}
        table["in_range"] = float(((ys[:, :2] > 50) & (ys[:, :2] < 5000)).all(-1).double().mean())
        table["sigma_x_um"] = [float(torch.quantile(ys[:, 0], q)) for q in (0.05, 0.5, 0.95)]
        table["sigma_y_um"] = [float(torch.quantile(ys[:, 1], q)) for q in (0.05, 0.5, 0.95)]
        table["emit_x_um"] = [float(torch.quantile(ys[:, 3], q)) * 1e6 for q in (0.05, 0.5, 0.95)]
        boxes[str(box)] = table
        samples_f[box] = f
    result = {"defaults": defaults, "solenoid_scan": solenoid, "boxes": boxes, "samples": samples, "seed": seed,
              "_f": {box: f.tolist() for box, f in samples_f.items()}}
    if starts == 0:
        return result
    best = best_of_box(sim, 9, starts=starts, steps=60, seed=seed)
    batch = box_inputs(13, 2000, seed + 1)
    with torch.no_grad():
        sim(batch[:10])  # warm-up
        cpu, wall = time.process_time(), time.perf_counter()
        sim(batch)
        batch_cpu, batch_wall = time.process_time() - cpu, time.perf_counter() - wall
    return {
        **result, "best_9": best, "batch_2000_cpu_s": batch_cpu, "batch_2000_wall_s": batch_wall, "starts": starts,
        "wall_s": time.perf_counter() - clock, "threads": torch.get_num_threads(),
        "machine": f"{os.cpu_count()}-core {platform.processor() or platform.machine()}",
        "load_average": os.getloadavg()[0],
    }


def markdown(results: dict) -> str:
    d, s, b = results["defaults"], results["solenoid_scan"], results["best_9"]
    ref_x, ref_y = REFERENCE_DEFAULT_SIZES_UM
    ok = {key: "yes" if held else "no" for key, held in within({
        "sigma_x_um": d["sigma_x_um"], "sigma_y_um": d["sigma_y_um"],
        **{f"{key}_{box}": results["boxes"][str(box)][key] for box in BOXES for key in ("median", "95%")}}).items()}
    lines = [
        "# Injector landscape: the simulator beside the published surrogate",
        "",
        (f"{results['samples']} uniform samples per box (seed {results['seed']}), inputs outside a box at their "
        "defaults; f = √(σx² + σy²) + |σx − σy| in mm. Reference: the published LCLS injector surrogate's "
        "documented statistics."),
        "",
        "## f quantiles (mm): simulator / reference",
        "",
        "| box | " + " | ".join(QUANTILES) + " | both sizes in 0.05–5 mm |",
        "|---|" + "---|" * (len(QUANTILES) + 1),
    ]
    for box, label in BOX_LABELS.items():
        t, r = results["boxes"][str(box)], REFERENCE[box]
        cells = [f"{t[k]:.3g} / {r[k]:.3g}" for k in QUANTILES]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {t['in_range']:.2f} |")
    lines += [
        "",
        "## Targets",
        "",
        "| figure | simulator | reference | within the target (defaults 20 %, quantiles 30 %) |",
        "|---|---|---|---|",
        f"| σx at defaults (µm) | {d['sigma_x_um']:.0f} | {ref_x:.0f} | {ok['sigma_x_um']} |",
        f"| σy at defaults (µm) | {d['sigma_y_um']:.0f} | {ref_y:.0f} | {ok['sigma_y_um']} |",
    ]
    for box in BOXES:
        t, r = results["boxes"][str(box)], REFERENCE[box]
        for key in ("median", "95%"):
            lines.append(f"| {key} f, {box}-box (mm) | {t[key]:.2f} | {r[key]:.2f} | {ok[f'{key}_{box}']} |")
    lines += [
        f"| εn x / y at defaults (µm) | {d['emit_x_um']:.2f} / {d['emit_y_um']:.2f} | 0.5–0.6 | |",
        (f"| solenoid scan: emittance minimum | {s['minimum_emit_um']:.2f} µm at {s['minimum_kgm']:.3f} kG·m | "
        "near the default 0.478 | |"),
        (f"| best f of the 9-box ({results['starts']} starts) | {b['f']:.3f} mm "
        f"({b['sigma_x_um']:.0f} / {b['sigma_y_um']:.0f} µm) | 0.05–0.06 mm, ≈35 µm each | |"),
        "",
        (f"A batch of 2000 settings: {results['batch_2000_cpu_s']:.2f} s of CPU on {results['threads']} thread "
        f"({results['batch_2000_wall_s']:.2f} s wall). Wall time {results['wall_s']:.0f} s on {results['machine']} "
        f"(shared with other jobs; load average {results['load_average']:.1f})."),
        "",
        f"## One physics choice changed at a time ({results['ablation_samples']} samples per box)",
        "",
        ("| model | σx / σy at defaults (µm) | εn x (µm) | emittance minimum | 9: median / p95 | 11: median / p95 "
        "| 13: median / p95 |"),
        "|---|---|---|---|---|---|---|",
    ]
    for label, row in results["ablations"].items():
        d, s = row["defaults"], row["solenoid_scan"]
        cells = [f"{row['boxes'][str(b)]['median']:.2f} / {row['boxes'][str(b)]['95%']:.1f}" for b in BOXES]
        lines.append(f"| {label} | {d['sigma_x_um']:.0f} / {d['sigma_y_um']:.0f} | {d['emit_x_um']:.2f} | "
                     f"{s['minimum_emit_um']:.2f} µm at {s['minimum_kgm']:.3f} | " + " | ".join(cells) + " |")
    reference = " | ".join(f"{REFERENCE[b]['median']:.2f} / {REFERENCE[b]['95%']:.1f}" for b in BOXES)
    lines += [f"| reference | {ref_x:.0f} / {ref_y:.0f} | 0.5–0.6 | near 0.478 | {reference} |", ""]
    lines += [
        f"## From the 9-variable box to the 11, one group widened at a time ({results['ablation_samples']} samples "
        "per box)",
        "",
        "| box | median | 95% | max | both sizes in 0.05–5 mm |",
        "|---|---|---|---|---|",
    ]
    for label, t in results["widening"].items():
        lines.append(f"| {label} | {t['median']:.2f} | {t['95%']:.1f} | {t['max']:.1f} | {t['in_range']:.2f} |")
    for box in (9, 11):
        r = REFERENCE[box]
        lines.append(f"| reference, {BOX_LABELS[box]} | {r['median']:.2f} | {r['95%']:.1f} | {r['max']:.1f} | |")
    s = results["solenoid_scan"]
    every = range(0, len(s["scan_kgm"]), 4)
    lines += [
        "",
        "SOL1 alone, the other inputs at their defaults:",
        "",
        "| SOL1 (kG·m) | " + " | ".join(f"{s['scan_kgm'][i]:.3f}" for i in every) + " |",
        "|---|" + "---|" * len(every),
        "| f (mm) | " + " | ".join(f"{s['f_mm'][i]:.2f}" for i in every) + " |",
        "| εn x (µm) | " + " | ".join(f"{s['emit_x_um'][i]:.2f}" for i in every) + " |",
        "",
    ]
    imp = results["impact"]
    lines += [
        "## Cathode to L0A against the public IMPACT-T run (lume-impact templates/lcls_injector)",
        "",
        "| z (m) | " + " | ".join(f"{z}" for z in IMPACT_T_ENVELOPE) + " | σz at L0A (µm) |",
        "|---|" + "---|" * (len(IMPACT_T_ENVELOPE) + 1),
    ]
    for label, env in imp.items():
        cells = [f"{env['x_rms_mm'][str(z)]:.2f} mm, {env['emit_x_um'][str(z)]:.2f} µm" for z in IMPACT_T_ENVELOPE]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {env['sigma_z_um']:.0f} |")
    cells = [f"{r:.2f} mm" + (f", {e:.2f} µm" if e is not None else "") for r, e in IMPACT_T_ENVELOPE.values()]
    lines += ["| IMPACT-T | " + " | ".join(cells) + f" | {IMPACT_T_SIGMA_Z_UM:.0f} (at 2 m) |", ""]
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=110)
    for ax, box in zip(axes, BOXES):
        f = torch.tensor(results["_f"][box])
        top = max(float(torch.quantile(f, 0.99)), REFERENCE[box]["max"])
        bins = torch.logspace(-2, torch.log10(torch.tensor(top * 1.05)).item(), 60)
        ax.hist(f.numpy(), bins=bins.numpy(), color="tab:blue", alpha=0.7, label="simulator")
        for key, style in (("5%", ":"), ("median", "-"), ("95%", "--")):
            ax.axvline(REFERENCE[box][key], color="k", ls=style, lw=1.2, label=f"reference {key}")
            ax.axvline(results["boxes"][str(box)][key], color="tab:blue", ls=style, lw=1.2)
        ax.set(xscale="log", xlabel="f (mm)", title=BOX_LABELS[box])
    axes[0].set_ylabel("samples")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("f on uniform samples: the simulator (histogram, blue lines) and the published surrogate's "
                 "5 % / median / 95 % (black)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20_000, help="uniform samples per box")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--starts", type=int, default=64, help="gradient-descent starts for the 9-box's best f")
    parser.add_argument("--ablation-samples", type=int, default=2000, help="samples per box for the ablation rows")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results = measure(InjectorSimulator(), args.samples, args.seed, args.starts)
    results["ablation_samples"] = args.ablation_samples
    results["ablations"] = {"this simulator": measure(InjectorSimulator(), args.ablation_samples, args.seed, 0, False)}
    for label, kwargs in tqdm(ABLATIONS.items(), desc="ablations", unit="model"):
        results["ablations"][label] = measure(InjectorSimulator(**kwargs), args.ablation_samples, args.seed, 0, False)
    for row in results["ablations"].values():
        del row["_f"]
    results["widening"] = {label: landscape(InjectorSimulator(), box, args.ablation_samples, args.seed)
                           for label, box in WIDENING.items()}
    impact = {"this simulator": envelope(InjectorSimulator()),
              "SOL1 flat 30 %": envelope(InjectorSimulator(lattice=Lattice(solenoid_flat=0.3))),
              "the defaults before the fit": envelope(InjectorSimulator(EARLIER_LATTICE, EARLIER_GUN)),
              "the defaults before the fit, SOL1 flat 30 %": envelope(InjectorSimulator(
                  replace(EARLIER_LATTICE, solenoid_flat=0.3), EARLIER_GUN))}
    results["impact"] = json.loads(json.dumps(impact))  # z keys as strings, as in results.json
    args.out.mkdir(parents=True, exist_ok=True)
    plot(results, args.out / "landscape.png")
    del results["_f"]
    (args.out / "results.json").write_text(json.dumps(results, indent=2))
    table = markdown(results)
    (args.out / "table.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
