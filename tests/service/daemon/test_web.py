"""The web view in a real browser: Debian's chromium, headless and off the network, driven by Playwright,
on `heron web` over the store the daemon writes while its runs go over Channel Access to the sim IOC.

Screenshots are kept in $HERON_TEST_ARTIFACTS (default: the test's own temporary folder).
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import yaml

from service.store import RunStore
from tests.service.daemon.conftest import SMALL, msg, wait_state
from tests.service.daemon.test_ca import start

RESULTS = Path(__file__).resolve().parents[3] / "benchmarks" / "results"
playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium")
pytestmark = [pytest.mark.timeout(240),
              pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt install chromium)")]
# Nothing the browser does may leave this host: no updates, no sync, no field trials, no safe browsing.
OFFLINE = ["--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-default-apps", "--no-first-run", "--metrics-recording-only", "--disable-extensions",
           "--disable-features=OptimizationHints,MediaRouter,Translate", "--no-sandbox"]


@pytest.fixture
def artifacts(tmp_path) -> Path:
    folder = Path(os.environ.get("HERON_TEST_ARTIFACTS", tmp_path)) / "web"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@pytest.fixture
def web(machine, store_path, tmp_path):
    """`heron web` on a free loopback port, over the daemon's store."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = (tmp_path / "web.log").open("wb")
    server = subprocess.Popen([sys.executable, "-m", "service.cli", "web", "--store", str(store_path),
                               "--results", str(RESULTS), "--listen", f"127.0.0.1:{port}"],
                              stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    while True:
        try:
            urllib.request.urlopen(url, timeout=1).read()
            break
        except OSError:
            assert server.poll() is None and time.monotonic() - t0 < 60, (tmp_path / "web.log").read_text()
            time.sleep(0.2)
    yield url
    server.terminate()
    server.wait(10)
    log.close()


@pytest.fixture
def browser():
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=OFFLINE)
        yield b
        b.close()


def test_the_live_page_follows_a_run_then_history_overlay_and_download(web, browser, configs, store_path, artifacts):
    # two seconds between evaluations: the page is up before the run ends on a busy box too (with 1 s, a
    # page load under a campaign on both cores came after the run's last evaluation)
    paced = {**SMALL, "settle": {**SMALL["settle"], "delay": 2.0}}
    (configs / "paced.yaml").write_text(yaml.safe_dump(paced))
    page = browser.new_page(viewport={"width": 1400, "height": 1100}, accept_downloads=True)
    page.goto(web)  # the browser started and the page answered before the run starts
    run_id = start("paced", store_path)
    page.goto(f"{web}/runs/{run_id}")
    store = RunStore(store_path, read_only=True)
    lags, n = [], 0
    while store.run(run_id).status == "running" or n < store.run(run_id).n_evaluations:
        now = store.run(run_id).n_evaluations
        if now > n:  # a new evaluation is in the store: how long until the page shows it
            t_stored, n = time.monotonic(), now
            page.wait_for_function(f"Number(document.body.dataset.evaluations) >= {n}", timeout=10_000)
            lags.append(time.monotonic() - t_stored)
        time.sleep(0.02)
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    page.wait_for_function("document.body.dataset.status === 'done'", timeout=10_000)
    for figure in ("plot", "variables"):  # redrawn for the last evaluation and the final status
        page.wait_for_function(f"(i => i.complete && i.naturalWidth > 0 && i.src.endsWith('n=7&status=done'))"
                               f"(document.getElementById('{figure}'))", timeout=30_000)
    page.screenshot(path=artifacts / "live.png", full_page=True)
    print("lags (s):", [round(x, 3) for x in lags])
    assert n == 7 and len(lags) >= 3  # evaluations the page caught one by one (some may land together)
    assert statistics.median(lags) < 1.0 and max(lags) < 3.0, lags  # a 0.2 s poll, a table fetch, a redraw
    assert page.locator("table.evaluations tr").count() == 1 + 7
    assert page.locator("#status").inner_text() == "done"
    assert "snapshot restored" in page.locator("#message").inner_text()

    second = start("small", store_path)
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    page.goto(web)  # the history: the newest first
    rows = page.locator("#runs tr")
    assert rows.nth(1).inner_text().strip().startswith(second) and rows.nth(2).inner_text().strip().startswith(run_id)
    page.goto(f"{web}/?config=paced")  # filtered by config
    shown = page.locator("#runs").inner_text()
    assert run_id in shown and second not in shown
    page.goto(f"{web}/?status=done")
    page.check(f"input[value='{run_id}']")
    page.check(f"input[value='{second}']")
    page.screenshot(path=artifacts / "history.png", full_page=True)
    page.click("#compare button")
    page.wait_for_function("document.getElementById('overlay').complete && "
                           "document.getElementById('overlay').naturalWidth > 0", timeout=30_000)
    assert run_id in page.content() and second in page.content()
    page.screenshot(path=artifacts / "overlay.png", full_page=True)

    page.goto(f"{web}/runs/{run_id}")  # a finished run from the history
    page.wait_for_function("document.getElementById('plot').complete && "
                           "document.getElementById('plot').naturalWidth > 0", timeout=30_000)
    with page.expect_download() as download:
        page.click("text=CSV")
    rows = list(csv.DictReader(io.StringIO(Path(download.value.path()).read_text())))
    assert [int(r["idx"]) for r in rows] == list(range(7))
    assert [float(r["objective"]) for r in rows] == pytest.approx([e.objective for e in store.evaluations(run_id)])
    page.screenshot(path=artifacts / "run.png", full_page=True)


def test_the_view_writes_nothing_and_takes_no_command(web, store_path):
    before = store_path.read_bytes()
    for method in ("POST", "PUT", "DELETE"):
        request = urllib.request.Request(f"{web}/", method=method, data=b"")
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(request, timeout=5)
        assert refused.value.code == 405
    for path in ("/results/..%2F..%2Fetc", "/runs/nope", "/runs/nope/export.csv"):
        with pytest.raises(urllib.error.HTTPError) as missing:
            urllib.request.urlopen(web + path, timeout=5)
        assert missing.value.code == 404
    assert store_path.read_bytes() == before


def test_the_campaign_results_are_browsable_with_their_command_and_commit(web):
    index = urllib.request.urlopen(f"{web}/results", timeout=10).read().decode()
    assert 'href="/results/constrained"' in index and 'href="/results/amis-transfer"' in index
    page = urllib.request.urlopen(f"{web}/results/constrained", timeout=10).read().decode()
    recorded = json.loads((RESULTS / "constrained" / "results.json").read_text())
    assert "heron bench constrained --runs 30 --steps 20" in page and recorded["commit"] in page
    assert "<table>" in page and 'src="/results/constrained/best_feasible.png"' in page
    page = urllib.request.urlopen(f"{web}/results/amis-transfer", timeout=10).read().decode()  # a campaign's
    recorded = json.loads((RESULTS / "amis-transfer" / "results.json").read_text())
    assert "heron bench amis-transfer --runs 30 --steps 20" in page and recorded["git_commit"] in page
    assert f"{recorded['machine']['cpu']} ({recorded['machine']['cpu_count']} cores)" in page
    with urllib.request.urlopen(f"{web}/results/constrained/best_feasible.png", timeout=10) as figure:
        assert figure.headers["Content-Type"] == "image/png" and figure.read(8) == b"\x89PNG\r\n\x1a\n"
