"""Benchmark campaigns mirroring the seed paper's figures: scenarios, a Dask runner, plots and tables."""
