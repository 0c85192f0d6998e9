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
    views = _Views(RunStore(store_path, read_only=True), results)
    routes = [
        Route("/", views.runs),
        Route("/latest", views.latest),
        Route("/runs/{run}", views.run_page),
        Route("/runs/{run}/table", views.run_table),
        Route("/runs/{run}/state", views.run_state),
        Route("/runs/{run}/stream", views.stream),
        Route("/runs/{run}/{figure:str}.png", views.figure),
        Route("/runs/{run}/{file:str}", views.export),
        Route("/compare", views.compare),
        Route("/compare.png", views.compare_png),
        Route("/results", views.results_index),
        Route("/results/{name}", views.result_page),
        Route("/results/{name}/{file}", views.result_file),
    ]
    app = Starlette(routes=routes)
    app.state.store = views.store
    return app


class _Views:
    """The routes' handlers, over one read-only store and one results folder (None: no results pages)."""

    def __init__(self, store: RunStore, results: Path | None) -> None:
        self.store = store
        self.results = results
        self.pages = Environment(loader=PackageLoader("service.web"), autoescape=select_autoescape())
        self.pages.filters.update(when=_when, num=_num)

    def page(self, template: str, **context: Any) -> HTMLResponse:
        """A page rendered from its template (the menu shows Results only with a results folder)."""
        return HTMLResponse(self.pages.get_template(template).render(results=self.results is not None, **context))

    @staticmethod
    async def read(fn: Callable[..., Any], *args: Any) -> Any:
        """A store read off the event loop (SQLite blocks, and may wait for the daemon's write)."""
        return await anyio.to_thread.run_sync(fn, *args)

    async def the_run(self, request: Request) -> RunRecord:
        """The run the path names, by id or unique prefix (404 if none)."""
        return await self._run(request.path_params["run"])

    async def _run(self, run_id: str) -> RunRecord:
        try:
            return await self.read(self.store.run, run_id)
        except KeyError as err:
            raise HTTPException(404, err.args[0]) from None

    async def runs(self, request: Request) -> HTMLResponse:
        """The runs, newest first, filtered by config, status and start date."""
        q = request.query_params
        config, status, since, until = q.get("config", ""), q.get("status", ""), q.get("since", ""), q.get("until", "")
        every: list[RunRecord] = await self.read(self.store.runs)
        shown = [r for r in reversed(every)
                 if (not config or r.config_name == config) and (not status or r.status == status)
                 and (not since or _when(r.started)[:10] >= since) and (not until or _when(r.started)[:10] <= until)]
        return self.page("runs.html", runs=shown, total=len(every), configs=sorted({r.config_name for r in every}),
                         statuses=STATUSES, config=config, status=status, since=since, until=until,
                         unrestored=await self.read(self.store.unrestored))

    async def latest(self, request: Request) -> Response:
        """A redirect to the latest run's page (to the runs when there is none)."""
        every = await self.read(self.store.runs)
        return RedirectResponse(f"/runs/{every[-1].id}" if every else "/", 303)

    async def run_page(self, request: Request) -> HTMLResponse:
        """A run's page: state, message, figures, evaluations, events and downloads."""
        run = await self.the_run(request)
        config = yaml.safe_load(run.config_yaml)
        return self.page("run.html", run=run, config=config, config_yaml=run.config_yaml,
                         events=await self.read(self.store.events, run.id),
                         unrestored=run.id in await self.read(self.store.unrestored),
                         **_table(config, await self.read(self.store.evaluations, run.id)))

    async def run_table(self, request: Request) -> HTMLResponse:
        """A run's evaluations table alone (what a live page reloads)."""
        run = await self.the_run(request)
        return self.page("table.html", run=run, **_table(yaml.safe_load(run.config_yaml),
                                                          await self.read(self.store.evaluations, run.id)))

    async def run_state(self, request: Request) -> Response:
        """What a live page follows, as JSON."""
        run = await self.the_run(request)
        return Response(json.dumps(_state(run, await self.read(self.store.unrestored))), media_type="application/json")

    async def stream(self, request: Request) -> StreamingResponse:
        """One event per change of the run's evaluation count or status, while the client listens."""
        run = await self.the_run(request)

        async def changes() -> AsyncIterator[str]:
            last: dict[str, Any] = {}
            while not await request.is_disconnected():
                state = _state(await self.read(self.store.run, run.id), await self.read(self.store.unrestored))
                if state != last:
                    last = state
                    yield f"data: {json.dumps(state)}\n\n"
                await asyncio.sleep(POLL_S)

        return StreamingResponse(changes(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})

    async def figure(self, request: Request) -> Response:
        """A run's figure: its best seen and prior quality, or its variables, as PNG."""
        run = await self.the_run(request)
        evaluations = await self.read(self.store.evaluations, run.id)
        if request.path_params["figure"] == "variables":
            variables = yaml.safe_load(run.config_yaml)["variables"]
            data = await self.read(charts.variables_png, run, evaluations, variables)
        elif any(e.observed and e.objective is not None for e in evaluations):
            data = await self.read(charts.run_png, run, evaluations, await self.read(self.store.events, run.id))
        else:
            raise HTTPException(404, f"run {run.id} has no measured evaluation yet")
        return Response(data, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def export(self, request: Request) -> Response:
        """A run's evaluations as a download: every column (CSV or Parquet) or Xopt's data (CSV)."""
        from service.store import export as formats

        run = await self.the_run(request)
        evaluations = await self.read(self.store.evaluations, run.id)
        name = request.path_params["file"]
        if name == "export.csv":
            body, kind = formats.heron_csv(evaluations), "text/csv"
        elif name == "xopt.csv":
            body, kind = formats.xopt_csv(evaluations, yaml.safe_load(run.config_yaml))[0], "text/csv"
        elif name == "export.parquet":
            try:
                body, kind = await self.read(formats.heron_parquet, evaluations), "application/vnd.apache.parquet"
            except ImportError:
                raise HTTPException(501, "Parquet needs pyarrow (pip install 'heron[export]')") from None
        else:
            raise HTTPException(404, f"no export {name}")
        filename = f"{run.id}.{name.replace('export.', '')}"
        return Response(body, media_type=kind, headers={"Content-Disposition": f'attachment; filename="{filename}"'})

    async def chosen(self, request: Request) -> list[tuple[RunRecord, list[Evaluation]]]:
        """The runs the query names (?run=A&run=B), each with its evaluations."""
        picked = []
        for run_id in request.query_params.getlist("run"):
            run = await self._run(run_id)
            picked.append((run, await self.read(self.store.evaluations, run.id)))
        return picked

    async def compare(self, request: Request) -> HTMLResponse:
        """The chosen runs' page, their best seen overlaid."""
        picked = await self.chosen(request)
        return self.page("compare.html", runs=[r for r, _ in picked], query=request.url.query)

    async def compare_png(self, request: Request) -> Response:
        """The chosen runs' best seen overlaid, as PNG."""
        picked = await self.chosen(request)
        if not picked:
            raise HTTPException(404, "name at least one run (?run=ID)")
        return Response(await self.read(charts.overlay_png, picked), media_type="image/png")

    def results_folders(self) -> dict[str, Path]:
        """The campaign folders of the results folder (those with a table), by name."""
        if self.results is None:
            raise HTTPException(404, "no results folder (heron web --results DIR)")
        return {p.name: p for p in self.results.iterdir() if (p / "table.md").is_file()}

    def results_folder(self, name: str) -> Path:
        """One campaign's folder, by the name a client sent (never a path it sent)."""
        folders = self.results_folders()
        if name not in folders:
            raise HTTPException(404, f"no results {name!r}")
        return folders[name]

    async def results_index(self, request: Request) -> HTMLResponse:
        """The campaigns in the results folder."""
        return self.page("results.html", names=sorted(self.results_folders()))

    async def result_page(self, request: Request) -> HTMLResponse:
        """A campaign's table, figures, command and commit."""
        import markdown

        folder = self.results_folder(request.path_params["name"])
        return self.page("result.html", name=folder.name, meta=_results_meta(folder),
                         # the results folder is the operator's (the checkout's), not a client's: its HTML is kept
                         table=markdown.markdown((folder / "table.md").read_text(), extensions=["tables"]),
                         figures=sorted(p.name for p in folder.iterdir() if p.suffix in FIGURES))

    async def result_file(self, request: Request) -> FileResponse:
        """One of a campaign's figures."""
        folder = self.results_folder(request.path_params["name"])
        files = {p.name: p for p in folder.iterdir() if p.suffix in FIGURES}
        if request.path_params["file"] not in files:
            raise HTTPException(404, "no such figure")
        return FileResponse(files[request.path_params["file"]])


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
