"""Clunk maps: batch simulation over parameter grids or Latin-hypercube samples.

spec (ranges, cases, chunks), apply (parameter names -> model and experiment), metrics (per
case), threshold (the clunk mass by bisection), runner (chunks on local processes or Dask), table
(Parquet/CSV, streamed, resumable) and driver (:func:`twin.sweep.driver.run_sweep`, all of it).

May import: twin.experiments, twin.solvers, twin.powertrain, twin.model.
"""
