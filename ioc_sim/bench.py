"""How long a full injector read takes over Channel Access on loopback.

``python -m ioc_sim.bench [--reads N] [IOC ARGS...]`` starts the injector IOC as a subprocess on a
free port and times N reads of every input readback (16) and every output (5) with pyepics, as the
daemon's ``EpicsMachine`` reads: all 21 gets in flight together (DBR_TIME, so with alarm severity),
then waiting for each. For comparison, also one get after the other, and the same reads from a bare
caproto server of 21 constant PVs in the same conditions (what the box and caproto cost by
themselves). Cases: magnets at rest, and one magnet trimming (the IOC re-evaluates the model each scan).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from service.ca_server import free_port, loopback_env


def _stats(seconds: list[float]) -> dict[str, float]:
    ms = np.array(seconds) * 1e3
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "max_ms": float(ms.max())}


def _bare_server(n: int) -> None:
    """A caproto server of ``n`` constant doubles, BENCH:0 … BENCH:n-1."""
    from caproto.asyncio.server import run
    from caproto.server import PVGroup, pvproperty
    from caproto.server.server import PVGroupMeta

    group = PVGroupMeta("Bare", (PVGroup,), {f"p{i}": pvproperty(name=f"BENCH:{i}", value=0.0) for i in range(n)})
    run(group("").pvdb)  # caproto as it comes: Nagle on (see service.ca_server)


def _time_reads(epics, names: list[str], reads: int) -> dict[str, dict[str, float]]:
    ca = epics.ca
    chids = [ca.create_channel(n, connect=False, auto_cb=False) for n in names]
    if not all(ca.connect_channel(c, timeout=60) for c in chids):
        raise RuntimeError(f"the server did not serve {names} within 60 s")
    types = [ca.promote_type(c, use_time=True) for c in chids]

    def parallel() -> None:
        for c, t in zip(chids, types):
            ca.get_with_metadata(c, ftype=t, wait=False)
        for c, t in zip(chids, types):
            assert ca.get_complete_with_metadata(c, ftype=t, timeout=2.0) is not None

    def sequential() -> None:
        for c, t in zip(chids, types):
            assert ca.get_with_metadata(c, ftype=t, timeout=2.0) is not None

    out = {}
    for read in (parallel, sequential):
        read()  # warm-up
        seconds = []
        for _ in range(reads):
            t = time.perf_counter()
            read()
            seconds.append(time.perf_counter() - t)
        out[read.__name__] = _stats(seconds)
    return out


def measure(reads: int = 200, ioc_args: tuple[str, ...] = ()) -> dict[str, dict[str, float]]:
    """Time full injector reads; returns {case: {median_ms, p95_ms, max_ms}}. Sets this process's CA env."""
    port = free_port()
    os.environ.update(loopback_env([port]))
    import epics  # reads the CA environment at its first call: after the lines above

    from models.registry import machine
    from service.machine.sim import input_pvs

    injector = machine("injector")
    model = injector.served_model()
    names = [p.readback or p.setpoint for p in (input_pvs(c, injector.read_only_inputs) for c in model.inputs)]
    names += model.output_names
    env = {**os.environ, "EPICS_CA_SERVER_PORT": str(port)}
    results = {}

    def serve(argv: list[str]) -> subprocess.Popen:
        return subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    bare = serve([sys.executable, "-m", "ioc_sim.bench", "--serve-bare", str(len(names))])
    try:
        for case, s in _time_reads(epics, [f"BENCH:{i}" for i in range(len(names))], reads).items():
            results[f"bare caproto, {case}"] = s
    finally:
        bare.terminate()
        bare.wait(10)
    ioc = serve([sys.executable, "-m", "ioc_sim", "--machine", "injector", *ioc_args])
    try:
        for case, s in _time_reads(epics, names, reads).items():
            results[f"IOC at rest, {case}"] = s
        # Trim QE01 slowly so that every scan re-evaluates the model meanwhile.
        epics.caput("SIM:INJECTOR:SLEW", 0.02, wait=True)
        epics.caput("QUAD:IN20:425:BCTRL", -7.0, wait=True)
        for case, s in _time_reads(epics, names, reads).items():
            results[f"IOC trimming, {case}"] = s
        return results
    finally:
        ioc.terminate()
        ioc.wait(10)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ioc_sim.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--reads", type=int, default=200)
    parser.add_argument("--serve-bare", type=int, metavar="N", help=argparse.SUPPRESS)
    parser.add_argument("ioc_args", nargs="*", help="passed to the IOC, after --")
    args = parser.parse_args(argv)
    if args.serve_bare:
        _bare_server(args.serve_bare)
        return 0
    results = measure(args.reads, tuple(args.ioc_args))
    print(f"full injector read over CA on loopback, {args.reads} reads of 21 PVs each:")
    for case, s in results.items():
        print(f"  {case:28s}  median {s['median_ms']:6.2f} ms   p95 {s['p95_ms']:6.2f} ms   max {s['max_ms']:6.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
