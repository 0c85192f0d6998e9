"""Run a scenario's (arm, run) grid as Dask tasks: a LocalCluster here, or any scheduler address.

Each task carries only names and integers; the worker builds the scenario once (cached per process)
and returns plain Python data. A failed task is recorded with its traceback instead of sinking the
campaign.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import traceback
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

import structlog
from tqdm import tqdm

from benchmarks.campaign.spec import Scenario, World


@functools.cache
def _world(scenario_name: str) -> World:
    from benchmarks.campaign.scenarios import get_scenario

    return get_scenario(scenario_name).build()


@functools.cache
def _quiet_worker() -> None:
    """Workers log warnings only and keep BoTorch's optimizer warnings off the progress bar: a failed
    GP fit is recorded per step (``fit_ok``) instead."""
    from service.logs import configure_logging

    configure_logging(level=os.environ.get("HERON_BENCH_LOG_LEVEL", "WARNING"))
    warnings.filterwarnings("ignore", module="botorch")
    warnings.filterwarnings("ignore", module="gpytorch")
    warnings.filterwarnings("ignore", module="linear_operator")


def run_task(scenario_name: str, arm_label: str, run: int, steps: int, base_seed: int) -> dict[str, Any]:
    """One Dask task: one BO run. Module level, so workers import it by name."""
    from benchmarks.campaign.loop import run_one
    from benchmarks.campaign.scenarios import get_scenario

    _quiet_worker()
    scenario = get_scenario(scenario_name)
    try:
        return run_one(scenario, _world(scenario_name), scenario.arm(arm_label), run, steps, base_seed)
    except Exception:  # noqa: BLE001 - reported in the results, the other runs go on
        return {"arm": arm_label, "run": run, "error": traceback.format_exc()}


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A client of the given scheduler, or of a LocalCluster of single-threaded worker processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    # Worker processes inherit the environment: one BLAS/OpenMP thread each.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    logging.getLogger("distributed").setLevel(logging.WARNING)  # cluster start-up chatter
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=40) as cluster, Client(cluster) as client:
        yield client


def run_campaign(
    scenario: Scenario,
    runs: int,
    steps: int,
    arms: Sequence[str] | None = None,
    scheduler: str | None = None,
    workers: int = 2,
    base_seed: int = 0,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """All (arm, run) pairs, sorted by arm and run; ``workers=0`` runs them here, one after the
    other, without Dask. Interrupted (Ctrl-C, SIGINT), it returns the runs every arm finished."""
    labels = list(arms) if arms else [a.label for a in scenario.arms]
    results: list[dict[str, Any]] = []
    try:
        for result in finished_runs(scenario, runs, steps, labels, scheduler, workers, base_seed, progress):
            results.append(result)
    except KeyboardInterrupt:
        done = [{r["run"] for r in results if r["arm"] == label} for label in labels]
        complete = set.intersection(*done)
        results = [r for r in results if r["run"] in complete]
        structlog.get_logger(__name__).warning("campaign interrupted", kept_runs=len(complete),
                                               note="the runs that every arm finished")
    return sorted(results, key=lambda r: (labels.index(r["arm"]), r["run"]))


def finished_runs(
    scenario: Scenario,
    runs: int,
    steps: int,
    labels: Sequence[str],
    scheduler: str | None,
    workers: int,
    base_seed: int,
    progress: bool,
) -> Iterator[dict[str, Any]]:
    """Each (arm, run)'s result as it finishes, runs interleaved across arms."""
    grid = [(label, run) for run in range(runs) for label in labels]
    with tqdm(total=len(grid), desc=scenario.name, unit="run", disable=not progress) as bar:
        if workers == 0 and not scheduler:
            for label, run in grid:
                yield run_task(scenario.name, label, run, steps, base_seed)
                bar.update()
            return
        from distributed import as_completed

        with dask_client(scheduler, workers) as client:
            futures = [client.submit(run_task, scenario.name, label, run, steps, base_seed, pure=False)
                       for label, run in grid]
            for future in as_completed(futures):
                yield future.result()
                bar.update()
