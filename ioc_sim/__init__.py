"""The simulated machine: a caproto soft-IOC backed by Heron's machine models."""
