"""Tests run in float64: every precision claim in the suite is a float64 claim."""

import gc
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Tracing makes many short-lived objects, and a worker keeps every program it compiled: with Python's default
# thresholds the cyclic collector walked that whole heap often enough to cost 7 % of a test file's CPU
# (tests/fit/test_fit.py: 9.9 s of 130 s; BENCHMARKS.md, "Session 26"). Cycles are still collected, later.
gc.set_threshold(100_000, 50, 100)
# camfit keeps compiled programs in a persistent cache; the suite must neither read a user's cache nor
# write one, so its workers share one folder of this run's own (a program another test file compiled is
# read, not compiled again) and the controller removes it at the end. CAMFIT_NO_CACHE=1 runs without.
if "PYTEST_XDIST_WORKER" not in os.environ:
    os.environ["CAMFIT_TEST_CACHE"] = tempfile.mkdtemp(prefix="camfit-test-cache-")
os.environ["CAMFIT_CACHE_DIR"] = os.environ["CAMFIT_TEST_CACHE"]
# A staged program's tenth call compiles its run-once stages again to run faster (``_compile_cache.TIER_UP_CALLS``):
# CPU the suite, which times nothing, would spend on every structure it fits ten times. tests/cli/
# test_compile_cache.py turns it on where it checks it.
os.environ["CAMFIT_TIER_UP"] = "0"
# The suite's time is XLA compilation, not running: compile with the CLI's quick-compile XLA options
# (camfit/_compile_cache.py: no LLVM backend optimisation, classic CPU emitters; measured: the ten
# foundation test files 124 s -> 82 s on 2 cores). Values are unchanged at the suite's tolerances; nothing
# here is timed.
from camfit._compile_cache import fast_compile_xla_flags  # noqa: E402

os.environ.setdefault("XLA_FLAGS", fast_compile_xla_flags())

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

@pytest.fixture(scope="session")
def stereo_9x6_dir() -> Path:
    """OpenCV's stereo sample shipped in the repository (camfit/data/opencv_stereo_9x6)."""
    from camfit.calib import sample_stereo_9x6

    return sample_stereo_9x6()


@pytest.fixture(scope="session")
def stereo_9x6_pairs(stereo_9x6_dir):
    """The sample's stored corners as float64 pairs: (object_points, image_size, left (V, N, 2), right (V, N, 2)),
    the views both cameras saw, in name order."""
    import numpy as np

    from camfit.calib import load_stored_corners

    obj, size, views = load_stored_corners(str(stereo_9x6_dir / "corners_9x6_subpix.npz"))
    names = sorted(set(views["left"]) & set(views["right"]))
    L = np.stack([views["left"][v] for v in names]).astype(np.float64)
    R = np.stack([views["right"][v] for v in names]).astype(np.float64)
    return obj, size, L, R


@pytest.hookimpl(tryfirst=True)
def pytest_unconfigure(config):
    if "PYTEST_XDIST_WORKER" in os.environ:
        # pytest's last garbage collection walks every object a worker's tests left (JAX's traces and
        # programs); execnet interrupts a worker still busy 5 s after it is told to stop, which printed a
        # KeyboardInterrupt traceback from jax's gc callback (issue 36). The worker is about to exit.
        gc.freeze()
    else:
        shutil.rmtree(os.environ.get("CAMFIT_TEST_CACHE", ""), ignore_errors=True)
