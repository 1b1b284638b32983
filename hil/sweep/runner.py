"""Run a sweep's points in parallel: a local process pool, or a Dask distributed cluster.

Workers import the project once and run many points each: the points go out in chunks
(one task per chunk, not per point), so the start-up of a Python process and its imports
(about 1 s here) is paid once per worker, not once per point. The pool's initializer hands
each worker the base config once; a Dask task carries it (a few KB) with its chunk.
Rows come back in point order whatever the order the chunks finish in.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from hil.sweep.evaluate import evaluate_point

_BASE: dict | None = None  # the worker's base config (set once by the pool's initializer)
#: what a point runs, imported once in the fork server that the pool's workers fork from
#: (each worker would import it again: ~1 s of CPU at the start of a sweep)
PRELOAD = (
    "hil.sweep.evaluate",
    "hil.daemon.inprocess_rig",
    "hil.daemon.controller_builder",
    "hil.metrics",
)


@dataclass(frozen=True)
class RunOptions:
    """What every point of one sweep shares."""

    duration_s: float | None
    metrics: tuple[str, ...]
    use_true: bool = True
    seed: int = 0


def _init_worker(base: dict) -> None:
    global _BASE
    _BASE = base


def run_chunk(
    chunk: Sequence[tuple[int, dict]], opts: RunOptions, base: dict | None = None
) -> list[dict]:
    """The rows of one chunk of (index, overrides) points, in the calling process."""
    base = base if base is not None else _BASE
    if base is None:
        raise RuntimeError("run_chunk: no base config (pool initializer not run)")
    return [
        evaluate_point(
            base,
            i,
            p,
            duration_s=opts.duration_s,
            metrics=opts.metrics,
            use_true=opts.use_true,
            seed=opts.seed,
        )
        for i, p in chunk
    ]


def chunked(points: Sequence[dict], size: int) -> list[list[tuple[int, dict]]]:
    items = list(enumerate(points))
    return [items[i : i + size] for i in range(0, len(items), size)]


def default_chunk(n_points: int, workers: int) -> int:
    """About four chunks per worker: few tasks, yet the last ones still balance the load."""
    return max(1, -(-n_points // (4 * max(1, workers))))


def default_workers() -> int:
    return max(
        1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    )


def run_points(
    base: dict,
    points: Sequence[dict],
    opts: RunOptions,
    *,
    workers: int | None = None,
    chunk: int | None = None,
    scheduler: str | None = None,
    on_progress: Callable[[int, int], object] | None = None,
) -> list[dict]:
    """Every point's row, in point order. ``workers=1`` and no scheduler: in this process
    (no pool); ``scheduler``: the address of a Dask distributed scheduler
    (``tcp://127.0.0.1:8786``) or a ``distributed.Client`` itself."""
    workers = workers or default_workers()
    chunks = chunked(points, chunk or default_chunk(len(points), workers))
    done = 0
    rows: list[dict] = []

    def collect(part: list[dict]) -> None:
        nonlocal done
        rows.extend(part)
        done += len(part)
        if on_progress is not None:
            on_progress(done, len(points))

    if scheduler is not None:
        _run_dask(scheduler, base, chunks, opts, collect)
    elif workers == 1:
        for c in chunks:
            collect(run_chunk(c, opts, base))
    else:
        _run_pool(base, chunks, opts, workers, collect)
    rows.sort(key=lambda r: r["index"])
    return rows


def _run_pool(base, chunks, opts, workers, collect) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # forkserver/spawn: no fork of a parent that may hold threads (the Dask client, a writer)
    ctx = multiprocessing.get_context("forkserver" if os.name == "posix" else "spawn")
    if os.name == "posix":  # no effect on a fork server already running
        ctx.set_forkserver_preload(list(PRELOAD))
    with ProcessPoolExecutor(
        max_workers=min(workers, len(chunks)) or 1,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(base,),
    ) as pool:
        futures = [pool.submit(run_chunk, c, opts) for c in chunks]
        for f in as_completed(futures):
            collect(f.result())


def _run_dask(scheduler, base, chunks, opts, collect) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - the extra is missing
        from hil.schema import ConfigError

        raise ConfigError(
            "--scheduler", scheduler, "needs dask and distributed: pip install 'hil-fo[sweep]'"
        ) from None
    own = not isinstance(scheduler, Client)
    client = Client(scheduler, timeout=30) if own else scheduler
    try:
        futures = client.map(run_chunk, chunks, opts=opts, base=base, pure=False)
        for f in as_completed(futures):
            collect(f.result())
    finally:
        if own:
            client.close()
