"""Heron's machine models: simulators, NN surrogates, the calibration wrapper and model I/O."""
