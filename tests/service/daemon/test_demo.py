"""Heron as a user installs it: a wheel built from this tree, installed in a fresh venv, run from an empty
folder. The README's demo (`heron demo`, shortened to 2 steps) starts `heron sim-ioc` and `heron serve
--configs DIR` from the installed package, and `heron init` + `heron config check` work there too.
Training, updating a model's channels and a campaign write into the working directory, never into the
installed package.

Fast and offline: the wheel is built without build isolation (setuptools from this venv) and installed
with --no-deps into a venv made --without-pip, whose one .pth file appends this venv's site-packages (for
torch and the other dependencies). Unlike --system-site-packages, which would give the base interpreter's
packages, that adds a plain path: this venv's own .pth files (the editable install of the checkout) are not
run, so `service`, `models` and `ioc_sim` can only come from the wheel. Measured on the shared 2-core box
under load (load average 7): wheel built and installed 5.1 s, demo 37 s, init and config check 11 s; 55 s in all.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[3]


def _run(argv: list[str], cwd: Path, timeout: float, env: dict[str, str] | None = None) -> str:
    return _completed(argv, cwd, timeout, env).stdout


def _completed(argv: list[str], cwd: Path, timeout: float, env: dict[str, str] | None = None
               ) -> subprocess.CompletedProcess:
    done = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{argv}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The `bin` folder of a fresh venv with Heron installed from a wheel of this tree."""
    work = tmp_path_factory.mktemp("wheel")
    src = work / "src"
    for name in ("service", "models", "ioc_sim", "benchmarks"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
          "-w", str(work / "dist"), str(src)], work, 300)
    (wheel,) = (work / "dist").glob("heron-*.whl")
    venv = work / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], work, 120)
    python = venv / "bin" / "python"
    purelib = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], work, 60)
    (Path(purelib.strip()) / "heron-test-deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", "--no-index",
          str(wheel)], work, 300)
    assert sysconfig.get_paths()["purelib"] != purelib.strip()
    return venv / "bin"


@pytest.fixture
def empty(tmp_path) -> Path:
    folder = tmp_path / "empty"
    folder.mkdir()
    return folder


def _fresh_env() -> dict[str, str]:
    """A fresh shell's environment: no CA settings (the demo picks its own ports), one thread per process."""
    return {**{k: v for k, v in os.environ.items() if not k.startswith(("EPICS_", "HERON_"))}, "OMP_NUM_THREADS": "1"}


def test_the_package_comes_from_the_wheel(installed, empty):
    out = _run([str(installed / "python"), "-c", "import service, models, ioc_sim; "
                "print(service.__file__, models.__file__, ioc_sim.__file__)"], empty, 60)
    assert all(str(installed.parent) in path for path in out.split()), out


def test_the_shipped_mismatches_come_with_the_wheel(installed, empty):
    out = _run([str(installed / "python"), "-c", "from models.mismatch import shipped_mismatches; "
                "print(*sorted(shipped_mismatches().values()))"], empty, 60)
    paths = out.split()
    assert [Path(p).name for p in paths] == ["lcls_experiment.yaml", "lcls_mild.yaml"], out
    assert all(str(installed.parent) in p for p in paths), out


@pytest.mark.timeout(300)
def test_demo_tunes_the_injector_over_channel_access_from_an_empty_folder(installed, empty):
    done = _completed([str(installed / "heron"), "demo", "--steps", "2"], empty, 280, _fresh_env())
    out = done.stdout
    assert "done after 2 steps" in out, out
    assert "caRepeater" not in done.stderr  # libca found a repeater: it did not look for the executable
    first, best = map(float, re.search(r"first point ([\d.]+), best ([\d.]+)", out).groups())
    assert best < first  # the first point is random over the 9-D box; tuning must beat it
    plot = Path(re.search(r"plot: (\S+\.png)", out).group(1))
    assert plot.stat().st_size > 10_000
    assert list(empty.iterdir()) == []  # the demo works in a folder of its own


@pytest.mark.timeout(200)
def test_init_writes_the_example_configs_which_check_out(installed, empty):
    _run([str(installed / "heron"), "init", "site"], empty, 60, _fresh_env())
    out = _run([str(installed / "heron"), "config", "check", "site/configs/injector_9d.yaml"], empty, 180, _fresh_env())
    assert "prior: injector (SurrogateModel, 16 inputs, 5 outputs)" in out and out.rstrip().endswith("ok "
           "(no machine was contacted; its drive limits are checked at START)"), out
    assert (empty / "site" / "phoebus" / "heron.bob").stat().st_size > 1000


def _package_files(bin_folder: Path) -> dict[str, str]:
    """Every file of Heron's installed packages (not the bytecode caches), with its content's hash."""
    purelib = Path(_run([str(bin_folder / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                        bin_folder, 60).strip())
    files = (p for name in ("service", "models", "ioc_sim", "benchmarks") for p in (purelib / name).rglob("*"))
    return {str(p.relative_to(purelib)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in files if p.is_file() and "__pycache__" not in p.parts}


@pytest.mark.timeout(300)
def test_train_update_channels_and_bench_write_into_the_working_directory_not_the_package(installed, empty):
    before = _package_files(installed)
    heron, env = str(installed / "heron"), _fresh_env()
    _run([heron, "train", "amis", "--quick", "--no-progress"], empty, 200, env)
    _run([heron, "models", "update-channels", "--machine", "amis", "amis_14N"], empty, 60, env)
    _run([heron, "bench", "amis-transfer", "--runs", "1", "--steps", "1", "--workers", "0", "--arms", "constant prior"],
         empty, 120, env)
    assert _package_files(installed) == before
    assert (empty / "heron-models" / "amis_14N_epochs_10" / "model.yaml").is_file()
    assert (empty / "heron-results" / "amis-transfer" / "results.json").is_file()
