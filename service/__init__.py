"""Heron's optimizer service: the engine, the machine interface and the daemon that wires them."""
