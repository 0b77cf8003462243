"""Worker processes that draw a calibration's figures while this process fits and writes its results.

``camfit calibrate`` spends more time on its figures than on its fit (matplotlib draws in Python, one core).
``start_figure_worker`` forks ``WORKERS`` processes at the start of the command, before this process starts
XLA (a fork after XLA's threads exist could hang); each imports matplotlib and loads its fonts while the
command detects corners and fits. A figure that needs the corners only (the coverage) is handed over before
the fit (``submit``) and drawn during it; ``fast_calibration_figures`` hands over the rest once the fit is
done (``draw_split``), and the pool gives each figure to the first free worker. Without started workers
(library calls, a platform without fork, XLA already running) every figure is drawn here, as before; a
figure whose worker died or failed is drawn here. ``CAMFIT_FIGURE_WORKER=0`` turns them off.

This process draws none: its own first figure would pay matplotlib's import and fonts, and loading matplotlib
on a thread during the fit or the detection slows those by more than it saves (the GIL; BENCHMARKS.md).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import sys

_POOL: cf.ProcessPoolExecutor | None = None
WORKERS = 2   # the figures' processes: the 2-core machine's two cores


def _xla_started() -> bool:
    xb = sys.modules.get("jax._src.xla_bridge")
    return bool(getattr(xb, "_backends", None))


def _warm() -> None:
    """In a worker, as it starts: import pyplot and load the fonts (a first text drawn), so that its first
    figure starts warm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    fig.text(0.5, 0.5, "0.1 px")
    fig.canvas.draw()
    plt.close(fig)


def start_figure_worker() -> bool:
    """Fork the workers now (True), or do nothing (False) where fork is unavailable, XLA already runs here, or
    the environment variable ``CAMFIT_FIGURE_WORKER`` is ``0``."""
    global _POOL
    if _POOL is not None:
        return True
    if os.environ.get("CAMFIT_FIGURE_WORKER", "1") == "0" or "fork" not in mp.get_all_start_methods() or \
            _xla_started():
        return False
    # With the fork method the pool starts all its processes at the first submission (each runs `_warm`).
    pool = cf.ProcessPoolExecutor(max_workers=WORKERS, mp_context=mp.get_context("fork"), initializer=_warm)
    pool.submit(int)
    _POOL = pool
    return True


def stop_figure_worker() -> None:
    """Shut the workers down (they are idle once the figures are drawn); the command's end calls this."""
    global _POOL
    if _POOL is not None:
        _POOL.shutdown(wait=True)
        _POOL = None


def figure_worker_started() -> bool:
    return _POOL is not None


def submit(fn, *args) -> cf.Future | None:
    """``fn(*args)`` on a worker, started now (a future), or None without workers."""
    if _POOL is None:
        return None
    try:
        return _POOL.submit(fn, *args)
    except RuntimeError:   # the pool was shut down or broke
        return None


def _result(fut: cf.Future, fn, args):
    """A future's figure, or ``fn(*args)`` drawn here when its worker broke or raised (a real error then
    raises here)."""
    try:
        return fut.result()
    except Exception:  # noqa: BLE001 - a broken pool or a failed draw there: draw here
        return fn(*args)


def draw_split(jobs: list, started: dict | None = None) -> list:
    """Run ``jobs`` [(function, args)] and return their results in order: on the workers when they are
    started (handed over in the list's order: put the longest first), else here. ``started``
    {function: future}: jobs already handed over (``submit``), whose results are taken from them."""
    futures = {i: started[fn] for i, (fn, _) in enumerate(jobs) if started and fn in started}
    for i, (fn, args) in enumerate(jobs):
        if i not in futures:
            fut = submit(fn, *args)
            if fut is not None:
                futures[i] = fut
    out = [None] * len(jobs)
    for i, (fn, args) in enumerate(jobs):
        if i not in futures:
            out[i] = fn(*args)
    for i, fut in futures.items():
        out[i] = _result(fut, *jobs[i])
    return out
