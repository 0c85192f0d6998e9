"""The `heron` command. Each sub-command lives in its own module with `add_arguments` and `run`.

Sub-command modules import heavy dependencies (torch, caproto) inside `run`, so `heron --help`
stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# sub-command → (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("service.demo", "run the end-to-end demo"),
    "train": ("models.training.cli", "train the shipped surrogates reproducibly"),
    "sim-ioc": ("ioc_sim.cli", "serve a simulated machine over Channel Access"),
    "serve": ("service.daemon.cli", "run the optimizer daemon"),
    "runs": ("service.store.cli", "list, show, export and plot stored runs"),
    "config": ("service.config_cli", "check run configs; import them from Xopt/Badger files, export them as VOCS"),
    "models": ("models.cli", "list the shipped models, export them (lume-torch), update their channels"),
    "init": ("service.site_files", "write the example run configs and the Phoebus screen into a folder"),
    "bench": ("benchmarks.cli", "run a benchmark campaign of the paper's scenarios"),
}


DAEMONS = ("serve", "sim-ioc")  # long-running servers: their logs are read by machines (journald, a collector)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="heron", description="Heron: NN-prior Bayesian optimization for accelerators."
    )
    parser.add_argument("--log-level", default="INFO")
    logs = parser.add_mutually_exclusive_group()
    logs.add_argument("--log-json", action="store_true",
                      help="one JSON object per log line (the default for `heron serve` and `heron sim-ioc`)")
    logs.add_argument("--log-console", action="store_true", help="log lines as text (the default for the others)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # Only the chosen sub-command's module is imported: the others may pull in heavy dependencies.
    chosen = next((a for a in argv if a in COMMANDS), None)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(argv).parse_args(argv)
    from service.logs import configure_logging

    json = args.log_json or (args.command in DAEMONS and not args.log_console)
    configure_logging(json=json, level=args.log_level)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
