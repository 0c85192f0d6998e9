"""`heron serve`: the optimizer daemon, run-control PVs over Channel Access.

The CA environment (EPICS_CA_ADDR_LIST for the machine, EPICS_CA_SERVER_PORT for the PVs served
here) is read by pyepics and caproto when they start, so set it before launching. The PVs are served
on EPICS_CAS_INTF_ADDR_LIST's interfaces, loopback when it is unset.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING

from service.store import location

if TYPE_CHECKING:
    from service.machine import Machine

# How long a shutdown waits for an active run to be aborted and its snapshot restored: a run config's
# default restore_timeout. The systemd unit's TimeoutStopSec and the container's --stop-timeout are longer.
SHUTDOWN_WAIT_S = 600.0
TRUSTED_ENV = "HERON_TRUSTED_MODELS"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of `heron serve`."""
    parser.add_argument("--prefix", default="HERON:", help="prefix of the run-control PVs (default HERON:)")
    parser.add_argument("--configs", default=os.environ.get("HERON_CONFIGS") or "configs",
                        help="folder of run config YAML files (default $HERON_CONFIGS, else ./configs; "
                             "`heron init DIR` writes the example configs into DIR/configs)")
    parser.add_argument("--trusted-models", action="append", metavar="DIR", type=Path,
                        help="a folder of lume-torch models (pickles) a run config with prior.trust may load; "
                             "repeatable (default: $HERON_TRUSTED_MODELS, folders separated by ':'; none: "
                             "no pickled model is ever loaded)")
    parser.add_argument("--store", default=location.default_store(), help=location.HELP)
    parser.add_argument("--dry-run", action="store_true", help="start with DRY_RUN on")
    parser.add_argument("--access", default=os.environ.get("HERON_ACCESS") or None, metavar="FILE",
                        help="who may write the command PVs: an ACF-style rules file (default $HERON_ACCESS; "
                             "without one, clients on this host only)")
    parser.add_argument("--read-only", action="store_true",
                        help="serve state only: every PV refuses writes (overrides --access)")
    parser.add_argument("--machine", default="epics", type=_machine_spec,
                        help="epics (default), or sim:NAME[:SPECIES] for a registry machine's simulator in-process "
                             "(e.g. sim:injector, sim:amis:16O)")
    parser.add_argument("--connect-timeout", type=float, default=2.0, help="seconds to wait for a machine PV")
    parser.add_argument("--no-ca-repeater", action="store_true",
                        help="do not start a CA repeater when the host runs none (it makes reconnects to a "
                             "restarted IOC prompt)")
    parser.add_argument("--protocols", default="ca", type=_protocols, metavar="ca[,pva]",
                        help="serve the run-control PVs over Channel Access (default) and PV Access too "
                             "(ca,pva; needs heron[pva]), on the same interfaces")
    parser.add_argument("--engine", choices=("process", "inline"), default="process",
                        help="where runs' engines compute: a worker process of their own (default), or in the "
                             "daemon's own process (inline)")
    parser.add_argument("--ca-serial", action="store_true",
                        help="send CA requests one at a time, for servers that leave Nagle on "
                             "(caproto without TCP_NODELAY); the default sends a read's or write's requests together")


def run(args: argparse.Namespace) -> int:
    """Serve the run-control PVs until SIGINT or SIGTERM; then abort any run, restore its snapshot, close the store.

    The exit status is 2 when the daemon cannot start (configs, trusted models, access file) or serve."""
    import logging
    import signal
    import threading
    from pathlib import Path

    import sdnotify
    import structlog
    from caproto import CaprotoRuntimeError

    from service.ca_server import serve
    from service.daemon import access
    from service.daemon.engine_host import EngineHost
    from service.daemon.runner import Runner
    from service.daemon.server import RefusalFilter, RunControl
    from service.store import RunStore

    log = structlog.get_logger(__name__)
    logging.getLogger("caproto").setLevel(logging.WARNING)
    logging.getLogger("caproto.circ").addFilter(RefusalFilter())
    configs = Path(args.configs)
    if not configs.is_dir():
        log.error("no configs folder", path=str(configs),
                  hint="give --configs DIR; `heron init DIR` writes the example configs into DIR/configs")
        return 2
    trusted = trusted_model_folders(args.trusted_models)
    missing = [str(d) for d in trusted if not d.is_dir()]
    if missing:
        log.error("no such trusted models folder", paths=missing)
        return 2
    rules = access.read_only() if args.read_only else access.loopback_only()
    if args.access and not args.read_only:
        try:
            rules = access.load(args.access)
        except access.AccessFileError as err:
            log.error("access rules not loaded", error=str(err))
            return 2
    interfaces = _interfaces()
    log.info("access", rules=rules.origin, writers=rules.writers(), interfaces=interfaces)
    log.info("configs", path=str(configs.resolve()), trusted_models=[str(d.resolve()) for d in trusted])
    notify = sdnotify.SystemdNotifier()  # a no-op when NOTIFY_SOCKET is unset (not under systemd)
    machine_factory = _machine_factory(args)
    engines = EngineHost() if args.engine == "process" else None
    runner = Runner(RunStore(args.store), configs, machine_factory, dry_run=args.dry_run, engines=engines,
                    trusted_models=trusted)

    def ready() -> None:
        notify.notify("READY=1")
        log.info("ready", prefix=args.prefix, store=args.store, protocols=sorted(args.protocols))
        # Served: now start the engine's worker and build a simulated machine (torch), so that the
        # first START does not wait for them; before, they would only slow the PVs' start.
        if engines is not None:
            engines.start()
        if args.machine != "epics":  # an EPICS machine is made by the run thread that uses it (pyepics)
            threading.Thread(target=machine_factory, name="heron-warm-up", daemon=True).start()

    group = RunControl(
        prefix=args.prefix, runner=runner, access=rules, on_ready=ready, on_beat=lambda: notify.notify("WATCHDOG=1")
    )
    runner.start()
    # SIGINT and SIGTERM end the event loop, then the run (if any) is aborted and restored; SIGINT too
    # when started as a background job of a non-interactive shell, which passes it on as ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    code = 0
    beside = None
    if "pva" in args.protocols:
        from service.daemon.pva_server import PvaRunControl
        from service.pva_mirror import mirror_forever

        def beside() -> Awaitable[None]:
            return mirror_forever(lambda loop: PvaRunControl(group, loop, interfaces))
    try:
        serve(group.pvdb, interfaces=interfaces, beside=beside)
    except KeyboardInterrupt:
        pass
    except CaprotoRuntimeError as err:  # e.g. an interface this host does not have
        log.error("cannot serve", interfaces=interfaces, error=f"{err}: {err.__cause__}")
        code = 2
    finally:
        notify.notify("STOPPING=1")
        log.info("shutting down: aborting any run and restoring its snapshot")
        runner.close(timeout=SHUTDOWN_WAIT_S)
        runner.store.close()
    return code


def trusted_model_folders(given: list[Path] | None) -> tuple[Path, ...]:
    """--trusted-models, else $HERON_TRUSTED_MODELS (os.pathsep-separated); empty: none."""
    if given is not None:
        return tuple(given)
    return tuple(Path(p) for p in os.environ.get(TRUSTED_ENV, "").split(os.pathsep) if p.strip())


def _protocols(text: str) -> frozenset[str]:
    chosen = frozenset(p.strip().lower() for p in text.split(",") if p.strip())
    if not chosen or not chosen <= {"ca", "pva"} or "ca" not in chosen:
        raise argparse.ArgumentTypeError(f"{text!r}: ca, or ca,pva")
    return chosen


def _interfaces() -> list[str]:
    """EPICS_CAS_INTF_ADDR_LIST's interfaces, else loopback; a loopback-only daemon beacons on loopback only."""
    from service.ca_server import is_loopback

    interfaces = os.environ.get("EPICS_CAS_INTF_ADDR_LIST", "").split() or ["127.0.0.1"]
    beacons_unset = not {"EPICS_CAS_BEACON_ADDR_LIST", "EPICS_CAS_AUTO_BEACON_ADDR_LIST"} & set(os.environ)
    if beacons_unset and all(is_loopback(i) for i in interfaces):
        os.environ.update(EPICS_CAS_BEACON_ADDR_LIST="127.255.255.255", EPICS_CAS_AUTO_BEACON_ADDR_LIST="NO")
    return interfaces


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


def _machine_factory(args: argparse.Namespace) -> Callable[[], Machine]:
    if args.machine == "epics":
        from service.machine.epics import start_repeater

        if not args.no_ca_repeater:
            start_repeater()

        def epics_machine() -> Machine:
            from service.machine.epics import EpicsMachine
            from service.machine.protocols import ProtocolMachine
            from service.machine.pva import PvaMachine
            from service.naming import CA, PVA

            return ProtocolMachine({
                CA: lambda: EpicsMachine(connect_timeout=args.connect_timeout, batch=not args.ca_serial),
                PVA: lambda: PvaMachine(get_timeout=args.connect_timeout),
            })

        return epics_machine

    import threading

    lock = threading.Lock()
    built: list[Machine] = []

    def sim_machine() -> Machine:
        """One machine for the daemon's life, as a real one would be; built on first use (torch)."""
        with lock:  # the warm-up thread and a first START may both ask
            if not built:
                from models.registry import simulator_of
                from service.machine import SimMachine

                built.append(SimMachine(simulator_of(args.machine)))
            return built[0]

    return sim_machine
