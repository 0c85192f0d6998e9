"""A campaign's outputs: JSON (config, provenance, every run), the PNG, and the markdown table."""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.campaign.plotting import plot_best_seen
from benchmarks.campaign.provenance import git_commit, machine_info, versions
from benchmarks.campaign.spec import Arm, Scenario, World
from benchmarks.campaign.stats import BAND, SAME_SETTING, compare, repeats, significant_steps, steps_to_match
from benchmarks.output import WORKING
from models.metrics import mae, pearson


def prior_accuracy(world: World, arm: Arm, batches: int = 10, size: int = 100, seed: int = 1234) -> dict[str, float]:
    """Pearson r and MAE of the arm's prior against the noise-free truth on uniform random points,
    as mean ± std over ``batches`` batches (the paper's tables give mean ± std)."""
    model = arm.prior_model(world)
    if model is None:
        return {}
    truth = world.objective_prior(world.machine).eval()
    prior = world.objective_prior(model).eval()
    lo, hi = world.bounds()
    g = torch.Generator().manual_seed(seed)
    rs: list[float | None] = []
    maes: list[float | None] = []
    with torch.no_grad():
        for _ in range(batches):
            x = lo + (hi - lo) * torch.rand(size, len(lo), generator=g, dtype=torch.float64)
            m, y = prior(x), truth(x)
            rs.append(pearson(m, y))
            maes.append(mae(m, y))
    defined = [r for r in rs if r is not None]
    errors = [m for m in maes if m is not None]
    r = (float(np.mean(defined)), float(np.std(defined))) if defined else (math.nan, math.nan)
    return {"r": r[0], "r_std": r[1], "mae": float(np.mean(errors)), "mae_std": float(np.std(errors))}


def table_steps(steps: int) -> list[int]:
    return sorted({s for s in (1, 5, 10, 20, steps) if s <= steps})


def summarise(
    scenario: Scenario,
    runs: list[dict[str, Any]],
    steps: int,
    accuracy: dict[str, dict],
    ranges: Sequence[float] | None = None,
) -> list[dict]:
    """Per arm: accuracy, and per table step the median best-seen with its 5–95 % band and, for the NN
    arms, the comparison with the constant prior (paired by run) and the steps it needs to match.
    With the variables' `ranges`, also how the search went (`search_diagnostics`)."""
    by_arm = {a.label: [r for r in runs if r["arm"] == a.label and "error" not in r] for a in scenario.arms}
    by_arm = {label: sorted(mine, key=lambda r: r["run"]) for label, mine in by_arm.items() if mine}
    constant = next((a.label for a in scenario.arms if a.constant and a.label in by_arm), None)
    constant_best = np.array([r["best"] for r in by_arm[constant]]) if constant else None
    rows = []
    for label, mine in by_arm.items():
        best = np.array([r["best"] for r in mine])
        final_r = _last(mine, "prior_r")
        final_mae = _last(mine, "prior_mae")
        lo, hi = np.percentile(best, BAND, axis=0)
        row: dict[str, Any] = {
            "arm": label,
            "runs": len(mine),
            **accuracy.get(label, {}),
            # the paper's measure in its experiment: the prior against the run's own measurements
            "in_run_r": float(np.median(final_r)) if final_r else None,
            "in_run_mae": float(np.median(final_mae)) if final_mae else None,
            "median_best": {str(s): float(np.median(best[:, s])) for s in table_steps(steps)},
            "band_best": {str(s): [float(lo[s]), float(hi[s])] for s in table_steps(steps)},
            "suggest_s_median": float(np.median([t for r in mine for t in r["suggest_s"]])) if steps else None,
        }
        if constant_best is not None and label != constant:
            row["vs_constant"] = {str(s): compare(best[:, s], constant_best[:, s], scenario.maximize)
                                  for s in table_steps(steps)}
            matched = steps_to_match(np.median(best, axis=0), np.median(constant_best, axis=0), scenario.maximize)
            row["constant_matches_at"] = {str(s): matched[s] for s in table_steps(steps)}
            row["significant_steps"] = significant_steps(best, constant_best, scenario.maximize)
        if ranges is not None:
            row["search"] = search_diagnostics(mine, ranges)
        against = [other for arm, other in scenario.comparisons if arm == label and other in by_arm]
        if against:
            other_best = {other: np.array([r["best"] for r in by_arm[other]]) for other in against}
            row["vs"] = {other: {str(s): compare(best[:, s], b[:, s], scenario.maximize) for s in table_steps(steps)}
                         for other, b in other_best.items()}
        rows.append(row)
    return rows


def search_diagnostics(runs: list[dict[str, Any]], ranges: Sequence[float]) -> dict[str, float | int | None]:
    """How an arm's runs searched: distinct settings evaluated (median), the most evaluations of one
    setting in any run and how many runs evaluated one setting more than 3 times (stats.repeats), and at
    the last step the median fitted noise (standardized units), prior weight w and lengthscale (each
    run's geometric mean over the variables, in units of the normalized box)."""
    counted = [repeats(r["x"], ranges) for r in runs]

    def last_median(values: list[float]) -> float | None:
        return float(np.median(values)) if values else None

    lengthscales = [float(np.exp(np.mean(np.log(ls)))) for ls in _last(runs, "lengthscales")]
    return {
        "distinct_median": float(np.median([d for d, _ in counted])),
        "evaluations": len(runs[0]["x"]),
        "most_repeats": max(m for _, m in counted),
        "runs_over_3": sum(m > 3 for _, m in counted),
        "noise_median": last_median(_last(runs, "noise")),
        "w_median": last_median(_last(runs, "prior_w")),
        "lengthscale_median": last_median(lengthscales),
    }


def _last(runs: list[dict[str, Any]], key: str) -> list[Any]:
    """Each run's last value of the trace `key` (the engine's state after the last step), where defined."""
    return [r[key][-1] for r in runs if r.get(key) and r[key][-1] is not None]


def _fmt(v: float | None, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{digits}g}"


def _p(v: float | None) -> str:
    return "–" if v is None else (f"{v:.2g}" if v >= 1e-3 else f"{v:.0e}")


def runs_of_steps(steps: Sequence[int]) -> str:
    """Steps as runs of consecutive ones: [1, 2, 3, 7] → "1–3, 7"; none → "none"."""
    runs: list[list[int]] = []
    for s in steps:
        if runs and s == runs[-1][-1] + 1:
            runs[-1].append(s)
        else:
            runs.append([s])
    return ", ".join(f"{r[0]}–{r[-1]}" if len(r) > 1 else str(r[0]) for r in runs) or "none"


def _compared(c: Mapping[str, Any]) -> str:
    return f"{c['better']}/{c['n']} ({c['tied']} tied) / {_p(c['p_wilcoxon'])} / {_p(c['p_mann_whitney'])}"


def markdown_table(scenario: Scenario, rows: list[dict], steps: int, extra: str = "") -> str:
    """Best seen per step (median and 5–95 % band), each NN prior against the constant one, and the
    scenario's further paired comparisons if it has any."""
    cols = table_steps(steps)
    head = ["prior", "runs", "r (random pts)", "MAE (random pts)", "r / MAE in run (median, last step)"]
    head += [f"best @ {s}: median [5–95 %]" for s in cols]
    lines = [
        f"# {scenario.title}",
        "",
        f"Mirrors the seed paper's {scenario.mirrors}. Objective: "
        f"{scenario.objective_label} ({'max' if scenario.maximize else 'min'}imized).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        r = f"{_fmt(row['r'], 2)} ± {_fmt(row['r_std'], 2)}" if "r" in row else "–"
        m = f"{_fmt(row['mae'])} ± {_fmt(row['mae_std'], 2)}" if "mae" in row else "–"
        in_run = "–" if row["in_run_r"] is None else f"{_fmt(row['in_run_r'], 2)} / {_fmt(row.get('in_run_mae'))}"
        cells = [row["arm"], str(row["runs"]), r, m, in_run]
        for s in cols:
            lo, hi = row["band_best"][str(s)]
            cells.append(f"{_fmt(row['median_best'][str(s)], 3)} [{_fmt(lo, 2)}–{_fmt(hi, 2)}]")
        lines.append("| " + " | ".join(cells) + " |")
    compared = [row for row in rows if "vs_constant" in row]
    if compared:
        head = ["prior"] + [f"@ {s}: better / p Wilcoxon / p M–W" for s in cols]
        head += ["constant matches at (steps)", "ahead at (steps)", "behind at (steps)"]
        lines += ["", "Against the constant prior, run i against run i (the same initial points and noise): how "
                  "many runs the prior beats its twin in (ties apart), the two-sided paired Wilcoxon and "
                  "Mann–Whitney p-values, the step at which the constant prior's median reaches the "
                  "prior's median at each table step (– : not within the campaign), and every step from 1 "
                  "at which the prior's median is ahead or behind with paired Wilcoxon p < 0.05.", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row in compared:
            cells = [row["arm"]]
            for s in cols:
                cells.append(_compared(row["vs_constant"][str(s)]))
            match = [row["constant_matches_at"][str(s)] for s in cols]
            cells.append(", ".join(f"{s}→{'–' if m is None else m}" for s, m in zip(cols, match)))
            cells += [runs_of_steps(row["significant_steps"][side]) for side in ("ahead", "behind")]
            lines.append("| " + " | ".join(cells) + " |")
    others = [(row["arm"], other, c) for row in rows for other, c in row.get("vs", {}).items()]
    if others:
        head = ["arm", "against"] + [f"@ {s}: better / p Wilcoxon / p M–W" for s in cols]
        lines += ["", "Further paired comparisons, run i against run i, as above.", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for arm, other, c in others:
            cells = [arm, other] + [_compared(c[str(s)]) for s in cols]
            lines.append("| " + " | ".join(cells) + " |")
    searched = [row for row in rows if "search" in row]
    if searched:
        lines += ["", "How each arm searched: distinct settings among a run's evaluations (median; two settings are "
                  f"one within {SAME_SETTING:g} of every variable's range), the most evaluations of one setting in "
                  "any run, the runs that evaluated one setting more than 3 times, and at the last step the median "
                  "fitted noise (standardized units), prior weight w and lengthscale (geometric mean, normalized "
                  "box).", "",
                  "| prior | distinct settings of evaluations | most evaluations of one setting | runs over 3 "
                  "| noise | w | lengthscale |", "|---|---|---|---|---|---|---|"]
        for row in searched:
            d = row["search"]
            lines.append(
                f"| {row['arm']} | {_fmt(d['distinct_median'])} of {d['evaluations']} | {d['most_repeats']} "
                f"| {d['runs_over_3']} | {_fmt(d['noise_median'], 2)} | {_fmt(d['w_median'], 2)} "
                f"| {_fmt(d['lengthscale_median'], 2)} |"
            )
    if extra:
        lines += ["", extra]
    return "\n".join(lines) + "\n"


def write_campaign(
    scenario: Scenario,
    world: World,
    runs: list[dict[str, Any]],
    config: dict[str, Any],
    wall_s: float,
    out: Path | None = None,
    commit: str | None = None,
) -> dict[str, Path]:
    """results.json, the figure and the table; `commit`: the code's (provenance.git_commit() when the
    campaign started), default: now."""
    out = (out or WORKING) / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    steps = config["steps"]
    accuracy = {a.label: prior_accuracy(world, a) for a in scenario.arms if a.label in config["arms"]}
    bounds = world.bounds()
    config = {**config, "ranges": (bounds[1] - bounds[0]).tolist()}
    rows = summarise(scenario, runs, steps, accuracy, config["ranges"])
    document = {
        "scenario": scenario.name,
        "title": scenario.title,
        "mirrors": scenario.mirrors,
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": wall_s,
        "config": {
            **config,
            "acquisition": dict(scenario.acquisition),
            "noise": scenario.noise,
            "arms_spec": [
                {"label": a.label, "prior": a.prior, "weight": dict(a.weight), "recalibrate_every": a.recalibrate_every,
                 "settings": dict(a.settings)}
                for a in scenario.arms
            ],
        },
        "notes": world.notes,
        "versions": versions(),
        "machine": machine_info(),
        "git_commit": commit or git_commit(),
        "summary": rows,
        "errors": [r for r in runs if "error" in r],
        "runs": [r for r in runs if "error" not in r],
    }
    return {"json": save_campaign(document, out), **render_campaign(scenario, document, out)}


GZIP_ABOVE = 4_000_000  # characters: a larger campaign document is written gzipped, results.json.gz


def save_campaign(document: dict[str, Any], folder: Path) -> Path:
    """A campaign document as JSON in `folder`, the runs' setpoints to 7 significant digits (a micro-unit
    on a 10-unit setting, far below any tolerance), their per-step lengthscales to 3 (the tables show 2)
    and without indentation: fel73's 30 runs of 53 points in 73-D were 8.3 MB as written before, 4.1 MB
    so, and its seven-arm variants campaign 7.6 MB gzipped with full lengthscales, 2.9 MB with 3 digits.
    Above GZIP_ABOVE it is results.json.gz instead. Returns the file written."""
    runs = [_rounded(r) for r in document["runs"]]
    text = json.dumps({**document, "runs": runs}, allow_nan=True)
    plain, packed = folder / "results.json", folder / "results.json.gz"
    if len(text) > GZIP_ABOVE:
        packed.write_bytes(gzip.compress(text.encode(), mtime=0))
        plain.unlink(missing_ok=True)
        return packed
    plain.write_text(text)
    packed.unlink(missing_ok=True)
    return plain


def _rounded(run: dict[str, Any]) -> dict[str, Any]:
    """A run as saved: its setpoints to 7 significant digits and its lengthscales to 3."""
    rounded = dict(run)
    if "x" in run:
        rounded["x"] = [[float(f"{v:.7g}") for v in point] for point in run["x"]]
    if run.get("lengthscales"):
        rounded["lengthscales"] = [None if ls is None else [float(f"{v:.3g}") for v in ls]
                                   for ls in run["lengthscales"]]
    return rounded


def load_campaign(folder: Path) -> dict[str, Any]:
    """The campaign document `save_campaign` wrote in `folder` (results.json or results.json.gz)."""
    packed = folder / "results.json.gz"
    if packed.exists():
        return json.loads(gzip.decompress(packed.read_bytes()))
    return json.loads((folder / "results.json").read_text())


def resummarise(scenario: Scenario, document: dict[str, Any]) -> list[dict]:
    """The summary recomputed from a results document's runs (after a scenario gained comparisons, say),
    keeping the prior accuracy it stored: that was measured on the world, which a replot does not build."""
    accuracy = {row["arm"]: {k: row[k] for k in ("r", "r_std", "mae", "mae_std") if k in row}
                for row in document["summary"]}
    config = document["config"]
    return summarise(scenario, document["runs"], config["steps"], accuracy, config.get("ranges"))


def _where(config: Mapping[str, Any]) -> str:
    scheduler = config.get("scheduler", "LocalCluster")
    if scheduler != "LocalCluster":
        return f"Dask scheduler {scheduler}"
    return "in-process" if config["workers"] == 0 else f"{config['workers']} Dask workers (LocalCluster)"


def render_campaign(scenario: Scenario, document: dict[str, Any], out: Path) -> dict[str, Path]:
    """The PNG and the markdown table of a campaign's results document (also: `heron bench --replot`)."""
    config, steps = document["config"], document["config"]["steps"]
    paths = {"png": out / "best_seen.png", "md": out / "table.md"}
    curves = {a.label: [r["best"] for r in document["runs"] if r["arm"] == a.label] for a in scenario.arms}
    curves = {k: v for k, v in curves.items() if v}
    plot_best_seen(
        curves,
        [a.label for a in scenario.arms if a.constant],
        f"{scenario.title}\n({config['runs']} runs × {steps} steps)",
        scenario.objective_label,
        paths["png"],
        logy=scenario.log_y,
    )
    paths["md"].write_text(campaign_table(scenario, document))
    return paths


def campaign_table(scenario: Scenario, document: dict[str, Any]) -> str:
    """The markdown of table.md: the document's stored summary and how the campaign ran."""
    config, machine, steps = document["config"], document["machine"], document["config"]["steps"]
    extra = (
        f"{config['runs']} runs × {steps} steps, {_where(config)}, wall time "
        f"{document['wall_s'] / 60:.1f} min on {machine['cpu_count']}-core {machine['cpu']} "
        f"(shared). Step 0 is the best of the initial points. Figure: `best_seen.png`."
    )
    return markdown_table(scenario, document["summary"], steps, extra)


def write_gp_scaling(
    result: dict[str, Any], config: dict[str, Any], wall_s: float, out: Path | None = None
) -> dict[str, Path]:
    from benchmarks.campaign.plotting import plot_scaling

    out = (out or WORKING) / "gp-scaling"
    out.mkdir(parents=True, exist_ok=True)
    document = {
        "scenario": "gp-scaling",
        "mirrors": "Fig. 'evaluation times'",
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": wall_s,
        "config": config,
        "versions": versions(),
        "machine": machine_info(),
        "git_commit": git_commit(),
        **result,
    }
    paths = {"json": out / "results.json", "png": out / "scaling.png", "md": out / "table.md"}
    paths["json"].write_text(json.dumps(document, indent=1))
    plot_scaling(result, paths["png"])
    nn = result["nn_inference_median_s"]
    lines = [
        "# GP prediction scaling",
        "",
        "Mirrors the seed paper's Fig. 'evaluation times'. Median time of "
        f"the posterior mean and variance on {result['n_test']} test points, from a fresh model, "
        f"single-threaded, over {config['repeats']} repeats; normalised by the NN prior's inference time "
        f"on the same points ({nn * 1e3:.3f} ms).",
        "",
        "| n | GP on n points (ms) | GP / NN | GP + NN prior (ms) | GP + NN prior / NN |",
        "|---|---|---|---|---|",
    ]
    for row in result["rows"]:
        lines.append(
            f"| {row['n']} | {np.median(row['gp_s']) * 1e3:.2f} | {row['gp_over_nn']:.1f} | "
            f"{np.median(row['gp_nn_prior_s']) * 1e3:.2f} | {row['gp_nn_prior_over_nn']:.1f} |"
        )
    m = document["machine"]
    lines += [
        "",
        f"Wall time {wall_s:.0f} s on {m['cpu_count']}-core {m['cpu']} (shared with other jobs). "
        "Figure: `scaling.png`.",
    ]
    paths["md"].write_text("\n".join(lines) + "\n")
    return paths
