"""The `heron` command. Each sub-command lives in its own module with `add_arguments` and `run`.

Sub-command modules import heavy dependencies (torch, caproto) inside `run`, so `heron --help`
stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from models.errors import HeronError
from service import __version__

# sub-command → (module, one-line help, one example shown under its --help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "demo": ("service.demo", "run the end-to-end demo", "heron demo"),
    "train": ("models.training.cli", "train the shipped surrogates reproducibly",
              "heron train injector --quick --out ./heron-models"),
    "serve": ("service.daemon.cli", "run the optimizer daemon",
              "heron serve --configs site/configs --store site/heron-runs.sqlite"),
    "runs": ("service.store.cli", "list, show, export and plot stored runs", "heron runs plot --out latest.png"),
    "config": ("service.config_cli", "check run configs; import them from Xopt/Badger files, export them as VOCS",
               "heron config check site/configs/*.yaml"),
    "models": ("models.cli", "list the shipped models, export them (lume-torch), update their channels",
               "heron models list"),
    "web": ("service.web.cli", "a read-only web view of the runs, live and past (needs heron[web])",
            "heron web --store site/heron-runs.sqlite"),
    "init": ("service.site_files", "write the example run configs and the Phoebus screen into a folder",
             "heron init site"),
}
# Commands the simulated IOC and the benchmarks add, as pyproject's "heron.commands" entry points (so
# that nothing here imports them): each module gives its HELP and EXAMPLE beside add_arguments and run.
PLUGIN_GROUP = "heron.commands"


def _plugin_commands() -> dict[str, tuple[str, str, str]]:
    from importlib.metadata import entry_points

    out = {}
    for point in entry_points(group=PLUGIN_GROUP):
        module = point.load()
        out[point.name] = (point.value, module.HELP, module.EXAMPLE)
    return out


COMMANDS.update(_plugin_commands())
# Optional packages (pyproject's extras) → the extra that installs them.
OPTIONAL = {"pyarrow": "export", "dask": "bench", "distributed": "bench", "p4p": "pva", "starlette": "web",
            "uvicorn": "web", "jinja2": "web", "markdown": "web"}


DAEMONS = ("serve", "sim-ioc")  # long-running servers: their logs are read by machines (journald, a collector)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The `heron` parser; only the module of the sub-command named in `argv` is imported (the others may be heavy)."""
    parser = argparse.ArgumentParser(
        prog="heron", description="Heron: NN-prior Bayesian optimization for accelerators."
    )
    parser.add_argument("--version", action="version", version=f"heron {__version__}")
    parser.add_argument("--log-level", default="INFO")
    logs = parser.add_mutually_exclusive_group()
    logs.add_argument("--log-json", action="store_true",
                      help="one JSON object per log line (the default for `heron serve` and `heron sim-ioc`)")
    logs.add_argument("--log-console", action="store_true", help="log lines as text (the default for the others)")
    # The same flags after the command (`heron serve --log-json`); SUPPRESS keeps the values given before it.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--log-level", default=argparse.SUPPRESS)
    common.add_argument("--log-json", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    common.add_argument("--log-console", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # Only the chosen sub-command's module is imported: the others may pull in heavy dependencies.
    chosen = next((a for a in argv if a in COMMANDS), None)
    for name, (module_name, help_text, example) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, parents=[common], epilog=f"example: {example}")
        if name == chosen:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run `heron` on `argv` (default: sys.argv[1:]); the exit status.

    A HeronError, or a missing optional package, is one line on stderr and status 2; a closed stdout ends it
    quietly (141)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser(argv).parse_args(argv)  # `sim-ioc --machine` lists the machines: plugins load here
    except HeronError as err:
        print(f"heron: {err}", file=sys.stderr)
        return 2
    from service.logs import configure_logging

    json = args.log_json or (args.command in DAEMONS and not args.log_console)
    configure_logging(json=json, level=args.log_level)
    try:
        code = int(args._run(args) or 0)
        sys.stdout.flush()  # here, not at exit: a closed pipe is then this function's to handle
        return code
    except HeronError as err:  # an error Heron raised on purpose says what to fix in one line
        print(f"heron {args.command}: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # `heron runs show | head`: the reader has gone. Stop quietly, as `cat` would (128 + SIGPIPE).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except ModuleNotFoundError as err:
        extra = OPTIONAL.get((err.name or "").split(".")[0])
        if extra is None:
            raise
        wanted = " ".join(f"'{r}'" for r in extra_requirements(extra))
        print(f"heron {args.command}: needs the optional package {err.name} (Heron's '{extra}' extra): "
              f"pip install {wanted}", file=sys.stderr)
        return 2


def extra_requirements(extra: str) -> list[str]:
    """The requirements of one of Heron's extras, as the installed package declares them (pyproject.toml):
    what to pip install, whether Heron came from a wheel, a checkout or an index."""
    from importlib.metadata import requires

    marker = f'extra == "{extra}"'
    return [r.split(";")[0].strip() for r in requires("heron") or () if r.split(";")[-1].strip() == marker]


if __name__ == "__main__":
    # `python -m service.cli` put the working directory first on sys.path: drop it, as -P would, so that
    # no module lying there is imported (a $HERON_MACHINES plugin among them) unless PYTHONPATH names it
    if not sys.flags.safe_path and sys.path[0] == os.getcwd():
        if os.getcwd() not in map(os.path.abspath, filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))):
            del sys.path[0]
    sys.exit(main())
