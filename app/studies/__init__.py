"""Studies over many simulated runs: gain and plant sweeps, robustness maps, auto-tuning.

Every point runs the one headless engine (app.experiments.runner) and the one metrics
implementation; the executors only decide where the points run (this machine's cores, or a
Dask cluster).
"""
