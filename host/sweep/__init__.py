"""Robustness sweeps on dask.distributed: ``hemsmc sweep``.

spec (parse, validate, sample values from (seed, index)) -> sample (one run on a worker -> one
row) -> run (scheduler, results.csv as samples finish, resume) -> report (summary.md, figures).
"""
