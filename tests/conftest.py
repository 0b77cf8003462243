"""Tests run in float64: every precision claim in the suite is a float64 claim."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The CLI keeps compiled programs in a persistent cache by default; the suite runs the CLI in-process
# and must neither read a user's cache nor write one (tests/cli/test_compile_cache.py tests the cache).
os.environ.setdefault("CAMFIT_NO_CACHE", "1")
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
