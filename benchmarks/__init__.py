"""Benchmarks: engine speed and the seed paper's results, as campaigns on Dask."""
