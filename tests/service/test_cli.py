"""The `heron` command line: where flags may go, what `heron serve --machine` accepts, each command's example."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from service.cli import COMMANDS, build_parser, main

REPO = Path(__file__).parents[2]


def parse(argv):
    return build_parser(argv).parse_args(argv)


def test_logging_flags_go_before_or_after_the_command():
    assert (parse(["--log-json", "serve"]).log_json, parse(["serve", "--log-json"]).log_json) == (True, True)
    assert parse(["serve"]).log_json is False and parse(["serve"]).log_level == "INFO"
    assert parse(["--log-level", "DEBUG", "serve"]).log_level == "DEBUG"
    assert parse(["serve", "--log-level", "WARNING"]).log_level == "WARNING"


@pytest.mark.parametrize("machine, error", [
    ("foo", "argument --machine: 'foo': use epics or sim:NAME[:SPECIES]"),
    ("sim:nope", "argument --machine: unknown machine 'nope'; known: amis, fel73, injector"),
    ("sim:amis:99X", "argument --machine: species '99X': amis has species ['14N', '16O']"),
])
def test_serve_refuses_a_machine_the_registry_does_not_know(machine, error, capsys, monkeypatch):
    monkeypatch.delenv("HERON_MACHINES", raising=False)  # the built-in machines only
    with pytest.raises(SystemExit) as exit_:
        main(["serve", "--machine", machine])
    assert exit_.value.code == 2 and error in capsys.readouterr().err


def test_serve_takes_the_registrys_machines():
    assert parse(["serve", "--machine", "sim:amis:16O"]).machine == "sim:amis:16O"
    assert parse(["serve"]).machine == "epics"


def _plugin(folder, name: str, body: str) -> None:
    (folder / f"{name}.py").write_text("from models.registry import MachineEntry\n" + body)


@pytest.mark.parametrize(
    ("modules", "body", "says"),
    [
        ("lab_nowhere", None, "cannot import lab_nowhere: ModuleNotFoundError: No module named 'lab_nowhere'"),
        ("lab_raises", "raise RuntimeError('no licence server')\n",
         "cannot import lab_raises: RuntimeError: no licence server"),
        ("lab_empty", "X = 1\n", "module lab_empty has no MACHINE = MachineEntry(...)"),
        ("lab_clash", "MACHINE = MachineEntry(name='injector', simulator='x:y')\n",
         "module lab_clash names machine 'injector', which is taken; rename it"),
    ],
    ids=["missing", "raising", "no-entry", "clash"],
)
def test_a_bad_machine_plugin_is_one_line_naming_it(tmp_path, modules, body, says):
    if body is not None:
        _plugin(tmp_path, modules, body)
    env = {**os.environ, "HERON_MACHINES": modules, "PYTHONPATH": str(tmp_path)}
    r = subprocess.run([sys.executable, "-m", "service.cli", "sim-ioc", "--list-pvs"], env=env, cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == f"heron: HERON_MACHINES: {says}", r.stderr


def test_python_m_imports_no_plugin_from_the_working_directory_unless_pythonpath_names_it(tmp_path):
    _plugin(tmp_path, "lab_here", "MACHINE = MachineEntry(name='here', simulator='lab_here:Sim')\n")
    argv = [sys.executable, "-m", "service.cli", "serve", "--machine", "sim:here", "--help"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"HERON_MACHINES": "lab_here"}
    r = subprocess.run(argv, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cannot import lab_here: ModuleNotFoundError" in r.stderr, r.stderr
    r = subprocess.run(argv, env=env | {"PYTHONPATH": str(tmp_path)}, cwd=tmp_path, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("name", COMMANDS)
def test_every_commands_help_ends_with_an_example_of_it(name, capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser([name]).parse_args([name, "--help"])
    example = COMMANDS[name][2]
    assert exit_.value.code == 0 and capsys.readouterr().out.rstrip().endswith(f"example: {example}")
    assert example.startswith(f"heron {name}")
