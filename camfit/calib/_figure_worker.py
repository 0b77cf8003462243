"""A second process that draws some of a calibration's figures while this one draws the others.

``camfit calibrate`` spends more time on its figures than on its fit (matplotlib draws in Python, one core).
``start_figure_worker`` forks one worker at the start of the command, before this process starts XLA (a
fork after XLA's threads exist could hang), and the worker imports matplotlib while the command detects
corners and fits; ``fast_calibration_figures`` then hands it part of the figures. Without a started worker
(library calls, a platform without fork, XLA already running) every figure is drawn here, as before; a
worker that dies is replaced by drawing its figures here. ``CAMFIT_FIGURE_WORKER=0`` turns it off.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import sys

_POOL: cf.ProcessPoolExecutor | None = None


def _xla_started() -> bool:
    xb = sys.modules.get("jax._src.xla_bridge")
    return bool(getattr(xb, "_backends", None))


def _warm() -> None:
    """In the worker: import pyplot and load the fonts (a first text drawn), so the first figure starts warm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    fig.text(0.5, 0.5, "0.1 px")
    fig.canvas.draw()
    plt.close(fig)


def start_figure_worker() -> bool:
    """Fork the worker now (True), or do nothing (False) where fork is unavailable, XLA already runs here, or
    the environment variable ``CAMFIT_FIGURE_WORKER`` is ``0``."""
    global _POOL
    if _POOL is not None:
        return True
    if os.environ.get("CAMFIT_FIGURE_WORKER", "1") == "0" or "fork" not in mp.get_all_start_methods() or \
            _xla_started():
        return False
    pool = cf.ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork"))
    pool.submit(_warm)
    _POOL = pool
    return True


def stop_figure_worker() -> None:
    """Shut the worker down (it is idle once the figures are drawn); the command's end calls this."""
    global _POOL
    if _POOL is not None:
        _POOL.shutdown(wait=True)
        _POOL = None


def figure_worker_started() -> bool:
    return _POOL is not None


def draw_split(jobs: list, remote: set) -> list:
    """Run ``jobs`` [(function, args)] and return their results in order: those whose function is in
    ``remote`` on the worker when one is started, the rest (and all, without a worker) here."""
    pool = _POOL
    futures = {}
    if pool is not None:
        for i, (fn, args) in enumerate(jobs):
            if fn in remote:
                try:
                    futures[i] = pool.submit(fn, *args)
                except RuntimeError:   # the pool was shut down or broke: draw here
                    break
    out = [None] * len(jobs)
    for i, (fn, args) in enumerate(jobs):
        if i not in futures:
            out[i] = fn(*args)
    for i, fut in futures.items():
        try:
            out[i] = fut.result()
        except cf.process.BrokenProcessPool:
            fn, args = jobs[i]
            out[i] = fn(*args)
    return out
