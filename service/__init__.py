"""Heron's optimizer service: the engine, the machine interface and the daemon that wires them."""

__version__ = "0.1.0"  # the package's one version: pyproject.toml reads it from here
