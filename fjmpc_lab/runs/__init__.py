"""Runs: the engine stepped over time, one run or many, and what is made of them.

``simulate`` (``Runner``: one closed loop), ``trajectory`` (a run's record and metrics),
``batch`` and ``runner_batch`` (many runs of one structure as arrays), ``lockstep`` (runs on
one clock), ``compare`` and ``report`` (the controllers side by side), ``sweep`` (parameter
grids, on ``sweep_dask`` clusters), ``csvio``. Imports only the engine.
"""
