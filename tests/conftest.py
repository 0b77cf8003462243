"""Tests run in float64: every precision claim in the suite is a float64 claim."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The CLI keeps compiled programs in a persistent cache by default; the suite runs the CLI in-process
# and must neither read a user's cache nor write one (tests/cli/test_compile_cache.py tests the cache).
os.environ.setdefault("CAMFIT_NO_CACHE", "1")
# The suite's time is XLA compilation, not running: skip LLVM's backend optimisation (measured:
# test_fit.py's recovery and solver tests 82 s -> 67 s on 2 cores). Results are unaffected at the
# suite's tolerances; nothing here is timed.
#
# Also compile with XLA's classic CPU emitters instead of the newer "fusion emitters": each small
# program compiles ~40% faster (measured: the ten foundation test files, 124 s -> 82 s on 2 cores;
# values are unchanged at the tests' tolerances). XLA aborts on flags it does not know, so this one
# is only added for the jaxlib line it was measured on.
def _xla_flags() -> str:
    flags = "--xla_backend_optimization_level=0"
    try:
        from importlib.metadata import version

        if version("jaxlib").startswith("0.10."):
            flags += " --xla_cpu_use_fusion_emitters=false"
    except Exception:  # noqa: BLE001 - no metadata: keep the portable flag only
        pass
    return flags


os.environ.setdefault("XLA_FLAGS", _xla_flags())

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

@pytest.fixture(scope="session")
def stereo_9x6_dir() -> Path:
    """OpenCV's stereo sample shipped in the repository (camfit/data/opencv_stereo_9x6)."""
    from camfit.calib import sample_stereo_9x6

    return sample_stereo_9x6()
