"""Speed benchmarks users feel: suggest() with the shipped priors, Heron beside Xopt, the daemon under load."""
