"""Where a study's points run: this machine's cores, or a Dask distributed cluster.

`local` uses a process pool of one worker per core; `dask://HOST:PORT` submits the same
chunks to a Dask scheduler. Both return results in the points' order and report progress.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from app.rt import lifeline
from app.studies.choices import parse_executor
from app.studies.evaluate import Study, evaluate_chunk

Progress = Callable[[int], None]  # called with the number of points just finished


def chunked(points: list[dict[str, Any]], workers: int, per_chunk: int | None = None) -> list[list[dict[str, Any]]]:
    """Chunks small enough to balance the workers and show progress, large enough to amortise a task."""
    size = per_chunk or max(1, min(200, len(points) // (8 * max(1, workers)) or 1))
    return [points[i : i + size] for i in range(0, len(points), size)]


def _start_worker(parent_pid: int) -> None:
    """A pool worker (forked): it dies with the process that runs the pool (app.rt.lifeline), warmed."""
    lifeline.preexec(parent_pid)()
    _warm_worker()


def _warm_worker() -> None:
    """Load the compiled engine once per worker (numba's cache), outside the timings of the points."""
    from app.experiments.plans import SinePlan
    from app.experiments.runner import simulate_plan

    simulate_plan(SinePlan(duration_s=0.01), "pi-mbpi")


def run_local(study: Study, points: list[dict[str, Any]], workers: int | None = None,
              progress: Progress | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Every core of this machine (workers=1: in this process, no pool)."""
    workers = workers or os.cpu_count() or 1
    chunks = chunked(points, workers)
    if workers == 1:
        out: list[dict[str, Any]] = []
        for c in chunks:
            out += evaluate_chunk(study, c)
            if progress:
                progress(len(c))
        return out
    results: list[list[dict[str, Any]] | None] = [None] * len(chunks)
    with ProcessPoolExecutor(max_workers=workers, initializer=_start_worker, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(evaluate_chunk, study, c): i for i, c in enumerate(chunks)}
        for fut in as_completed(futures):
            i = futures[fut]
            results[i] = fut.result()
            if progress:
                progress(len(chunks[i]))
    return [r for chunk in results for r in (chunk or [])]


def run_dask(study: Study, points: list[dict[str, Any]], address: str,
             progress: Progress | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """The same chunks on a Dask cluster (its scheduler at address, tcp://HOST:PORT)."""
    from distributed import Client
    from distributed import as_completed as dask_completed

    with Client(address, timeout="10s") as client:
        workers = max(1, sum(client.nthreads().values()))
        client.run(_warm_worker)
        chunks = chunked(points, workers)
        futures = client.map(evaluate_chunk, [study] * len(chunks), chunks, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[list[dict[str, Any]] | None] = [None] * len(chunks)
        for fut in dask_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            if progress:
                progress(len(chunks[i]))
    return [r for chunk in results for r in (chunk or [])]


def run_points(study: Study, points: list[dict[str, Any]], executor: str = "local",
               workers: int | None = None, progress: Progress | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Dispatch on the executor: `local` or `dask://HOST:PORT` (ValueError naming it otherwise)."""
    address = parse_executor(executor)
    if address is None:
        return run_local(study, points, workers, progress)
    return run_dask(study, points, address, progress)
