"""The web view: a Starlette application over a run store (read-only) and a campaign results folder.

    /                       the runs, filterable by config, status and date; tick runs to overlay them
    /runs/ID                a run: state, message, UNRESTORED, figures, evaluations, events, downloads;
                            it follows a running run live (server-sent events from /runs/ID/stream)
    /runs/ID/export.csv     every column; xopt.csv: Xopt's data; export.parquet: every column as Parquet
    /compare?run=A&run=B    the runs' best seen overlaid
    /results                the campaign results: each table, figure, command and commit

Nothing here writes: the store is opened read-only, and no route takes a command. A run is found by
id (or unique prefix) in the store and a results page by its folder's name in the results folder;
no path a client sends is opened.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import math
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import anyio
import yaml
from jinja2 import Environment, PackageLoader, select_autoescape
from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, RedirectResponse, Response, StreamingResponse
from starlette.routing import Route

from service.store.db import Evaluation, RunRecord, RunStore
from service.web import charts

STATUSES = ("running", "done", "stopped", "aborted", "fault", "interrupted")
POLL_S = 0.2  # how often a live page's stream looks for a new evaluation in the store
FIGURES = (".png", ".svg")


def _when(t: float | None) -> str:
    return "" if t is None else dt.datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S")


def _num(v: float | None, fmt: str = ".6g") -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def create_app(store_path: Path, results: Path | None = None) -> Starlette:
    """The application over the store at `store_path` and the campaign results folder `results` (None:
    no results pages)."""
    store = RunStore(store_path, read_only=True)
    pages = Environment(loader=PackageLoader("service.web"), autoescape=select_autoescape())
    pages.filters.update(when=_when, num=_num)

    def page(template: str, **context: Any) -> HTMLResponse:
        return HTMLResponse(pages.get_template(template).render(results=results is not None, **context))

    async def read(fn: Callable[..., Any], *args: Any) -> Any:
        """A store read off the event loop (SQLite blocks, and may wait for the daemon's write)."""
        return await anyio.to_thread.run_sync(fn, *args)

    async def the_run(request: Request) -> RunRecord:
        try:
            return await read(store.run, request.path_params["run"])
        except KeyError as err:
            raise HTTPException(404, err.args[0]) from None

    async def runs(request: Request) -> HTMLResponse:
        q = request.query_params
        config, status, since, until = q.get("config", ""), q.get("status", ""), q.get("since", ""), q.get("until", "")
        every: list[RunRecord] = await read(store.runs)
        shown = [r for r in reversed(every)
                 if (not config or r.config_name == config) and (not status or r.status == status)
                 and (not since or _when(r.started)[:10] >= since) and (not until or _when(r.started)[:10] <= until)]
        return page("runs.html", runs=shown, total=len(every), configs=sorted({r.config_name for r in every}),
                    statuses=STATUSES, config=config, status=status, since=since, until=until,
                    unrestored=await read(store.unrestored))

    async def latest(request: Request) -> Response:
        every = await read(store.runs)
        if not every:
            return RedirectResponse("/", 303)
        return RedirectResponse(f"/runs/{every[-1].id}", 303)

    async def run_page(request: Request) -> HTMLResponse:
        run = await the_run(request)
        config = yaml.safe_load(run.config_yaml)
        return page("run.html", run=run, config=config, config_yaml=run.config_yaml,
                    events=await read(store.events, run.id), unrestored=run.id in await read(store.unrestored),
                    **_table(config, await read(store.evaluations, run.id)))

    async def run_table(request: Request) -> HTMLResponse:
        run = await the_run(request)
        return page("table.html", run=run, **_table(yaml.safe_load(run.config_yaml),
                                                     await read(store.evaluations, run.id)))

    async def run_state(request: Request) -> Response:
        run = await the_run(request)
        return Response(json.dumps(_state(run, await read(store.unrestored))), media_type="application/json")

    async def stream(request: Request) -> StreamingResponse:
        """One event per change of the run's evaluation count or status, while the client listens."""
        run = await the_run(request)

        async def changes() -> AsyncIterator[str]:
            last: dict[str, Any] = {}
            while not await request.is_disconnected():
                state = _state(await read(store.run, run.id), await read(store.unrestored))
                if state != last:
                    last = state
                    yield f"data: {json.dumps(state)}\n\n"
                await asyncio.sleep(POLL_S)

        return StreamingResponse(changes(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})

    async def figure(request: Request) -> Response:
        run = await the_run(request)
        evaluations = await read(store.evaluations, run.id)
        kind = request.path_params["figure"]
        if kind == "variables":
            data = await read(charts.variables_png, run, evaluations, yaml.safe_load(run.config_yaml)["variables"])
        elif any(e.observed and e.objective is not None for e in evaluations):
            data = await read(charts.run_png, run, evaluations, await read(store.events, run.id))
        else:
            raise HTTPException(404, f"run {run.id} has no measured evaluation yet")
        return Response(data, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def export(request: Request) -> Response:
        from service.store import export as formats

        run = await the_run(request)
        evaluations = await read(store.evaluations, run.id)
        name = request.path_params["file"]
        if name == "export.csv":
            body, kind = formats.heron_csv(evaluations), "text/csv"
        elif name == "xopt.csv":
            body, kind = formats.xopt_csv(evaluations, yaml.safe_load(run.config_yaml))[0], "text/csv"
        elif name == "export.parquet":
            try:
                body, kind = await read(formats.heron_parquet, evaluations), "application/vnd.apache.parquet"
            except ImportError:
                raise HTTPException(501, "Parquet needs pyarrow (pip install 'heron[export]')") from None
        else:
            raise HTTPException(404, f"no export {name}")
        filename = f"{run.id}.{name.replace('export.', '')}"
        return Response(body, media_type=kind, headers={"Content-Disposition": f'attachment; filename="{filename}"'})

    async def chosen(request: Request) -> list[tuple[RunRecord, list[Evaluation]]]:
        ids = request.query_params.getlist("run")
        out = []
        for rid in ids:
            try:
                run = await read(store.run, rid)
            except KeyError as err:
                raise HTTPException(404, err.args[0]) from None
            out.append((run, await read(store.evaluations, run.id)))
        return out

    async def compare(request: Request) -> HTMLResponse:
        picked = await chosen(request)
        return page("compare.html", runs=[r for r, _ in picked], query=request.url.query)

    async def compare_png(request: Request) -> Response:
        picked = await chosen(request)
        if not picked:
            raise HTTPException(404, "name at least one run (?run=ID)")
        return Response(await read(charts.overlay_png, picked), media_type="image/png")

    def results_folder(name: str) -> Path:
        if results is None:
            raise HTTPException(404, "no results folder (heron web --results DIR)")
        folders = {p.name: p for p in results.iterdir() if (p / "table.md").is_file()}
        if name not in folders:
            raise HTTPException(404, f"no results {name!r}")
        return folders[name]

    async def results_index(request: Request) -> HTMLResponse:
        if results is None:
            raise HTTPException(404, "no results folder (heron web --results DIR)")
        names = sorted(p.name for p in results.iterdir() if (p / "table.md").is_file())
        return page("results.html", names=names)

    async def result_page(request: Request) -> HTMLResponse:
        import markdown

        folder = results_folder(request.path_params["name"])
        meta = _results_meta(folder)
        return page("result.html", name=folder.name, meta=meta,
                    # the results folder is the operator's (the checkout's), not a client's: its HTML is kept
                    table=markdown.markdown((folder / "table.md").read_text(), extensions=["tables"]),
                    figures=sorted(p.name for p in folder.iterdir() if p.suffix in FIGURES))

    async def result_file(request: Request) -> FileResponse:
        folder = results_folder(request.path_params["name"])
        files = {p.name: p for p in folder.iterdir() if p.suffix in FIGURES}
        if request.path_params["file"] not in files:
            raise HTTPException(404, "no such figure")
        return FileResponse(files[request.path_params["file"]])

    routes = [
        Route("/", runs),
        Route("/latest", latest),
        Route("/runs/{run}", run_page),
        Route("/runs/{run}/table", run_table),
        Route("/runs/{run}/state", run_state),
        Route("/runs/{run}/stream", stream),
        Route("/runs/{run}/{figure:str}.png", figure),
        Route("/runs/{run}/{file:str}", export),
        Route("/compare", compare),
        Route("/compare.png", compare_png),
        Route("/results", results_index),
        Route("/results/{name}", result_page),
        Route("/results/{name}/{file}", result_file),
    ]
    app = Starlette(routes=routes)
    app.state.store = store
    return app


def _state(run: RunRecord, unrestored: list[str]) -> dict[str, Any]:
    """What a live page follows: the evaluation count, the status and message, whether restore failed."""
    return {"n": run.n_evaluations, "status": run.status, "message": run.message,
            "best": run.best_objective, "unrestored": run.id in unrestored}


def _table(config: dict[str, Any], evaluations: list[Evaluation]) -> dict[str, Any]:
    """The evaluations table: one column per variable, the objective, the prior's prediction, r, MAE and
    w, each constraint's value (and whether it held), and the flags."""
    return {"variables": [v["name"] for v in config["variables"]],
            "constraints": config.get("constraints") or [],
            "evaluations": list(reversed(evaluations))}  # the newest first


def _results_meta(folder: Path) -> dict[str, Any]:
    """The command and commit that produced a campaign's results (from its results.json, when it has one)."""
    import gzip

    path = folder / "results.json"
    if path.is_file():
        data = json.loads(path.read_text())
    elif (folder / "results.json.gz").is_file():  # the large campaigns' (benchmarks/results/README.md)
        data = json.loads(gzip.decompress((folder / "results.json.gz").read_bytes()))
    else:
        return {}
    cfg = data.get("config") or {}
    flags = " ".join(f"--{k} {v}" for k, v in cfg.items() if k in ("runs", "steps", "seed"))
    # constrained's keys, then the campaigns' (whose machine is a record: the CPU and its cores)
    commit = data.get("commit") or data.get("git_commit", "")
    machine = data.get("machine", "")
    if isinstance(machine, dict):
        machine = f"{machine.get('cpu', '')} ({machine.get('cpu_count', '?')} cores)"
    return {"command": f"heron bench {folder.name} {flags}".strip(), "commit": commit, "machine": machine,
            "wall_s": data.get("wall_s")}
