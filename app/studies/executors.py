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


SCHEDULER_WAIT_S = 5.0
"""How long a study waits for a Dask scheduler to say what it is, before anything is accepted."""


def check_executor(executor: str, field: str = "executor", timeout_s: float = SCHEDULER_WAIT_S) -> None:
    """ValueError naming `field` unless `executor` is `local` or a Dask scheduler that answers within
    `timeout_s`: asked its identity over Dask's own protocol (distributed.comm), the whole exchange
    bounded, since a port that is not a scheduler's (the dashboard's, another service) can leave
    Dask's handshake waiting for ever, or read a length of exabytes from what it answers."""
    import asyncio

    address = parse_executor(executor, field)
    if address is None:
        return

    from distributed.comm import connect  # imported before the clock starts

    async def identity() -> Any:
        comm = await connect(address, timeout=0.6 * timeout_s)  # its own retries end first: their cause is said
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        reply = asyncio.run(asyncio.wait_for(identity(), timeout_s))
    except TimeoutError:
        raise ValueError(f"{field}: nothing answered as a Dask scheduler at {executor} within {timeout_s:g} s "
                         "(the scheduler's port, not its dashboard's?)") from None  # fmt: skip
    except OSError as exc:
        cause: BaseException = exc  # connect()'s "timed out" wraps the refusal or the unknown name
        while cause.__cause__ is not None:
            cause = cause.__cause__
        if isinstance(cause, TimeoutError | asyncio.CancelledError):  # a name not resolved, a host silent
            why = f"no connection within {0.6 * timeout_s:g} s"
        else:
            why = (cause.strerror if isinstance(cause, OSError) and cause.strerror
                   else str(cause).splitlines()[0] if str(cause) else type(cause).__name__)  # fmt: skip
        raise ValueError(f"{field}: no Dask scheduler answers at {executor} ({why})") from None
    except Exception:  # garbage read as Dask's frames: a MemoryError, a decoding error, …
        raise ValueError(f"{field}: {executor} answers, but not as a Dask scheduler") from None
    kind = reply.get("type") if isinstance(reply, dict) else None
    if kind != "Scheduler":
        raise ValueError(f"{field}: {executor} answers, but not as a Dask scheduler"
                         + (f" (a {kind})" if isinstance(kind, str) else ""))  # fmt: skip


def run_points(study: Study, points: list[dict[str, Any]], executor: str = "local",
               workers: int | None = None, progress: Progress | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Dispatch on the executor: `local` or `dask://HOST:PORT` (ValueError naming it otherwise)."""
    address = parse_executor(executor)
    if address is None:
        return run_local(study, points, workers, progress)
    return run_dask(study, points, address, progress)
