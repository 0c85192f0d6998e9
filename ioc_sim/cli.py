"""``heron sim-ioc``: serve a simulated machine over Channel Access.

The server port comes from ``EPICS_CA_SERVER_PORT`` and the interfaces from
``EPICS_CAS_INTF_ADDR_LIST``, as for any caproto server.
"""

from __future__ import annotations

import argparse
import logging
import signal

from models.registry import machines

HELP = "serve a simulated machine over Channel Access"
EXAMPLE = "heron sim-ioc --machine injector"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--machine", choices=sorted(machines()),
                        help="a machine of the registry (without it, --model is served alone: SIM:MODEL:)")
    parser.add_argument("--model", metavar="PATH",
                        help="a lume-torch model YAML to serve instead of the machine's default model")
    parser.add_argument("--trust-model", action="store_true", help="allow --model to unpickle code (lume-torch .pt)")
    parser.add_argument("--species", help="AMIS: the ion species at start, and the one --model is for (default 14N)")
    parser.add_argument(
        "--tune-measured",
        action="store_true",
        help="serve the inputs the machine only measures (LCLS laser) as setpoints, e.g. for the 13-D problem",
    )
    parser.add_argument("--mismatch", metavar="FILE|NAME",
                        help="YAML of input/output offsets, scales and drift rates, or a shipped one's name")
    parser.add_argument("--noise", type=float, default=0.01, help="relative rms noise of each output (default 0.01)")
    parser.add_argument("--readback-noise", type=float, default=1e-4, help="rms readback noise, fraction of range")
    parser.add_argument("--slew", type=float, default=0.5, help="readback slew rate, ranges per second (default 0.5)")
    parser.add_argument("--scan-rate", type=float, default=10.0, help="updates per second (default 10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--prefix", default="", help="prepended to every PV name")
    parser.add_argument("--list-pvs", action="store_true", help="print the PV names and exit")
    parser.add_argument("--protocols", default="ca", choices=["ca", "ca,pva"],
                        help="serve over Channel Access (default), or PV Access too (ca,pva; needs heron[pva])")
    parser.add_argument("--screen", action="append", default=[], metavar="NAME=SIZE_X,SIZE_Y",
                        help="with --protocols ca,pva: a screen camera NAME (an NTNDArray) showing a Gaussian spot "
                             "of the rms sizes the output PVs SIZE_X, SIZE_Y show; repeatable")
    parser.add_argument("--screen-pixel", type=float, default=25.0,
                        help="a screen pixel, in the sizes' unit (default 25, e.g. µm)")


class _RefusedPuts(logging.Filter):
    """caproto logs every refused put (a limit violation, a putter's ValueError) as an ERROR with a
    traceback. For a simulated machine that is ordinary traffic: one warning line instead."""

    def __init__(self, log):
        super().__init__()
        self.log = log

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if record.getMessage().startswith("Invalid write request") and isinstance(exc, (ValueError, KeyError)):
            self.log.warning("put refused", reason=str(exc))
            return False
        return True


def run(args: argparse.Namespace) -> int:
    import structlog
    from caproto import AccessRights

    from ioc_sim.assemble import ioc_from_args
    from ioc_sim.server import serve

    log = structlog.get_logger(__name__)
    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("caproto").setLevel(logging.WARNING)  # its INFO is one line per client connect
    logging.getLogger("caproto.circ").addFilter(_RefusedPuts(log))
    if args.machine is None and args.model is None:
        log.error("cannot start the IOC", error="give --machine NAME, or --model PATH to serve a model alone")
        return 2
    try:
        ioc = ioc_from_args(args)
        screens = _screens(args, ioc.pvdb)
    except (ValueError, KeyError, OSError) as e:  # bad flags, mismatch file or model file
        log.error("cannot start the IOC", error=str(e))
        return 2
    if args.list_pvs:
        for name, pv in ioc.pvdb.items():
            access = "RW" if pv.check_access("", "") & AccessRights.WRITE else "RO"
            print(f"{name}\t{pv.data_type.name}\t{access}")
        return 0
    # SIGINT and SIGTERM both shut down cleanly, even when started where SIGINT is ignored (a
    # background job of a non-interactive shell passes SIG_IGN on to its children).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)
    log.info("serving", machine=ioc.entry.name, model=args.model, pvs=len(ioc.pvdb), prefix=args.prefix)
    serve(ioc.pvdb, pva=args.protocols == "ca,pva", screens=screens, screen_pixel=args.screen_pixel)
    log.info("stopped")
    return 0


def _screens(args: argparse.Namespace, pvdb: dict) -> dict[str, tuple[str, str]]:
    """The --screen cameras, their names and size PVs prefixed as every PV; ValueError for a bad one."""
    from ioc_sim.screen import parse_screen

    if args.screen and args.protocols != "ca,pva":
        raise ValueError("--screen serves an image over PV Access: add --protocols ca,pva")
    screens = {}
    for text in args.screen:
        name, sizes = parse_screen(text)
        sizes = (args.prefix + sizes[0], args.prefix + sizes[1])
        unknown = [pv for pv in sizes if pv not in pvdb]
        if unknown:
            raise ValueError(f"--screen {text!r}: no PV {', '.join(unknown)} on this IOC")
        screens[args.prefix + name] = sizes
    return screens


def _interrupt(signum, frame):
    raise KeyboardInterrupt
