"""`heron serve`: the optimizer daemon, run-control PVs over Channel Access.

The CA environment (EPICS_CA_ADDR_LIST for the machine, EPICS_CA_SERVER_PORT for the PVs served
here) is read by pyepics and caproto when they start, so set it before launching.
"""

from __future__ import annotations

import argparse
import os


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--prefix", default="HERON:", help="prefix of the run-control PVs (default HERON:)")
    parser.add_argument("--configs", default="deploy/configs", help="folder of run config YAML files")
    parser.add_argument("--store", default=os.environ.get("HERON_STORE", "heron-runs.sqlite"),
                        help="run store (SQLite; default $HERON_STORE or ./heron-runs.sqlite)")
    parser.add_argument("--dry-run", action="store_true", help="start with DRY_RUN on")
    parser.add_argument("--machine", default="epics", type=_machine_spec,
                        help="epics (default), or sim:NAME[:SPECIES] for a registry machine's simulator in-process "
                             "(e.g. sim:injector, sim:amis:16O)")
    parser.add_argument("--connect-timeout", type=float, default=2.0, help="seconds to wait for a machine PV")
    parser.add_argument("--ca-serial", action="store_true",
                        help="send CA requests one at a time, for servers that leave Nagle on "
                             "(caproto without TCP_NODELAY); the default sends a read's or write's requests together")


def run(args: argparse.Namespace) -> int:
    import logging
    import signal
    import warnings
    from pathlib import Path

    import sdnotify
    import structlog

    from service.ca_server import serve
    from service.daemon.runner import Runner
    from service.daemon.server import RunControl
    from service.store import RunStore

    log = structlog.get_logger(__name__)
    logging.getLogger("caproto").setLevel(logging.WARNING)
    # Python warnings (e.g. from the acquisition optimizer) as JSON log lines too, one per event.
    warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: log.warning(
        "python warning", category=category.__name__, message=str(message), where=f"{filename}:{lineno}")
    configs = Path(args.configs)
    if not configs.is_dir():
        log.error("no configs folder", path=str(configs))
        return 2
    notify = sdnotify.SystemdNotifier()  # a no-op when NOTIFY_SOCKET is unset (not under systemd)
    runner = Runner(RunStore(args.store), configs, _machine_factory(args), dry_run=args.dry_run)
    def ready() -> None:
        notify.notify("READY=1")
        log.info("ready", prefix=args.prefix, store=args.store)

    group = RunControl(prefix=args.prefix, runner=runner, on_ready=ready, on_beat=lambda: notify.notify("WATCHDOG=1"))
    runner.start()
    # SIGTERM as SIGINT: both end the event loop, then the run (if any) is aborted and restored.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        serve(group.pvdb, interfaces=_interfaces())
    except KeyboardInterrupt:
        pass
    finally:
        notify.notify("STOPPING=1")
        log.info("shutting down: aborting any run and restoring its snapshot")
        runner.close()
        runner.store.close()
    return 0


def _interfaces() -> list[str]:
    return os.environ.get("EPICS_CAS_INTF_ADDR_LIST", "0.0.0.0").split()


def _machine_spec(text: str) -> str:
    """`epics` or `sim:NAME[:SPECIES]` of a registry machine; argparse reports a ValueError by the flag."""
    if text != "epics":
        from models.registry import machine

        kind, _, rest = text.partition(":")
        name, _, species = rest.partition(":")
        if kind != "sim":
            raise argparse.ArgumentTypeError(f"{text!r}: use epics or sim:NAME[:SPECIES]")
        try:
            machine(name).check_species(species or None)
        except (KeyError, ValueError) as err:
            raise argparse.ArgumentTypeError(err.args[0]) from None
    return text


def _machine_factory(args: argparse.Namespace):
    if args.machine == "epics":
        from service.machine.epics import EpicsMachine

        return lambda: EpicsMachine(connect_timeout=args.connect_timeout, batch=not args.ca_serial)
    from models.registry import simulator_of
    from service.machine import SimMachine

    machine = SimMachine(simulator_of(args.machine))
    return lambda: machine  # one machine for the daemon's life, as a real one would be
