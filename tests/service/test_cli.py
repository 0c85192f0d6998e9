"""The `heron` command line: where flags may go, and what `heron serve --machine` accepts."""

import pytest

from service.cli import build_parser, main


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
