"""The optimizer daemon: run-control PVs (caproto), the run loop, the wiring of engine and machine."""
