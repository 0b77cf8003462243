"""The end of an xdist worker (loaded by every worker of a whole-suite run, which collects this folder).

pytest's last garbage collection (``unraisableexception``, at unconfigure) walks every object the worker's
tests left (JAX's traces and compiled programs, millions after a quarter of the suite, many of them the
in-process CLI runs'). execnet gives a worker 5 s after the controller says it is done, then sends it SIGINT,
which surfaced as a ``KeyboardInterrupt`` traceback in jax's ``_xla_gc_callback`` (issue 36). The worker is
about to exit, so its long-lived objects are frozen out of that collection first.
"""

import gc
import os

import pytest


@pytest.hookimpl(tryfirst=True)
def pytest_unconfigure(config):
    if "PYTEST_XDIST_WORKER" in os.environ:
        gc.freeze()
