"""`heron web`: serve the read-only web view of a run store (and, given one, a campaign results folder)."""

from __future__ import annotations

import argparse
from pathlib import Path

from service.store.location import HELP as STORE_HELP
from service.store.location import default_store

LOOPBACK = "127.0.0.1:8080"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of `heron web`."""
    parser.add_argument("--store", default=default_store(), help=STORE_HELP + "; opened read-only")
    parser.add_argument("--results", type=Path, metavar="DIR",
                        help="campaign results to browse (default: ./benchmarks/results in a checkout, else none)")
    parser.add_argument("--listen", default=LOOPBACK, metavar="HOST:PORT",
                        help=f"where to listen (default {LOOPBACK}: this host only; 0.0.0.0:PORT exposes the "
                             "runs to the network)")


def run(args: argparse.Namespace) -> int:
    """Serve the web view with uvicorn until stopped; SystemExit for a bad --listen or a missing store."""
    import uvicorn

    from service.web.app import create_app

    host, _, port = args.listen.rpartition(":")
    if not host or not port.isdigit():
        raise SystemExit(f"heron web: --listen {args.listen!r}: expected HOST:PORT")
    results = args.results or (Path("benchmarks/results") if Path("benchmarks/results").is_dir() else None)
    if not Path(args.store).is_file():
        raise SystemExit(f"heron web: no run store {args.store} (give --store, or run `heron serve` first)")
    print(f"heron web: {args.store} (read-only) on http://{host}:{port}/", flush=True)
    uvicorn.run(create_app(Path(args.store), results), host=host.strip("[]"), port=int(port), log_level="warning")
    return 0
