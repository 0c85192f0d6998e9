"""The README and the documentation site: short, linked, free of what a reader cannot see, and with
references that cover every config field, command and PV (they are generated from the code)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


def _reference():
    spec = importlib.util.spec_from_file_location("docs_reference", ROOT / "docs" / "hooks" / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 250


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_finds_its_file(page):
    for target, _ in LINK.findall(page.read_text()):
        if target.startswith(("http://", "https://", "mailto:")):
            continue
        # the site serves benchmarks/results/ under results/ (docs/hooks/reference.py)
        served = ROOT / "benchmarks" / target if page.parent.name == "docs" and target.startswith("results/") else None
        assert (page.parent / target).exists() or (served and served.exists()), f"{page.name}: {target}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_page_names_an_issue_or_a_place_the_reader_cannot_see(page):
    text = page.read_text()
    for pattern in (r"\bissues? \d+", r"\(#\d+\)", r"\.\./shared", r"/tmp/xopt", r"\b(Intel|AMD) box\b",
                    r"\bof mine\b"):
        assert not re.search(pattern, text), f"{page.name}: {re.search(pattern, text).group(0)!r}"


def test_the_config_reference_describes_every_field():
    from service.config import RunConfig

    text = _reference().config_reference()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert all(not line.rstrip().endswith("|  |") for line in rows), [r for r in rows if r.rstrip().endswith("|  |")]
    assert {f"| `{name}` |" for name in RunConfig.model_fields} <= {row[: row.index("` |") + 3] for row in rows}


def test_the_cli_reference_has_every_command_and_flag():
    from service.cli import COMMANDS

    text = _reference().cli_reference()
    for name in COMMANDS:
        assert f"## `heron {name}`" in text
    for flag in ("--trusted-models", "--access", "--store", "--out", "--replot", "--trust-model"):
        assert f"| `{flag}` |" in text


def test_the_pv_reference_has_every_served_pv():
    from service.daemon.server import RunControl

    text = _reference().pv_reference()
    for prop in RunControl._pvs_.values():
        assert f"| `$(P){prop.pvspec.name}` |" in text


def test_the_engine_example_in_the_physicists_guide_runs(capsys):
    """The guide's Python example, as a reader would paste it: it must run and print the engine's state."""
    text = (ROOT / "docs" / "physicists.md").read_text()
    code = text[text.index("```python\n") + len("```python\n"):]
    exec(compile(code[: code.index("```")], "physicists.md", "exec"), {})
    assert "prior_w=" in capsys.readouterr().out
