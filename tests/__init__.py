"""Heron's tests, a package: `tests/ioc_sim` must be `tests.ioc_sim`, or it would shadow the `ioc_sim` package."""
