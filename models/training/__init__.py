"""Reproducible training of Heron's shipped surrogates: data from the simulators, fits, accuracy tables."""
