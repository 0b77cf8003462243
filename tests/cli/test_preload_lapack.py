"""The command line's LAPACK preload (``camfit/_compile_cache.preload_lapack``): JAX's CPU factorisations work
from the two extension modules loaded by file, without importing the package ``scipy.linalg``, and scipy.linalg
works as usual when imported afterwards. In a fresh interpreter (the preload acts on ``sys.modules``). And the
command line starts without OpenCV."""

import subprocess
import sys

SCRIPT = r"""
import sys
import numpy as np
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from camfit._compile_cache import LAPACK_MODULES, preload_lapack

assert "scipy.linalg" not in sys.modules
assert preload_lapack() is True
assert all(m in sys.modules for m in LAPACK_MODULES)
A = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
b = np.array([1.0, -2.0, 0.5])
# Cholesky, SVD, eigh and LU solve: LAPACK kernels on CPU, against numpy's own LAPACK.
assert np.allclose(jnp.linalg.cholesky(A), np.linalg.cholesky(A), rtol=0, atol=1e-14)
assert np.allclose(jnp.linalg.svd(A, compute_uv=False), np.linalg.svd(A, compute_uv=False), rtol=0, atol=1e-13)
assert np.allclose(jnp.linalg.eigh(A)[0], np.linalg.eigh(A)[0], rtol=0, atol=1e-13)
assert np.allclose(jnp.linalg.solve(A, b), np.linalg.solve(A, b), rtol=0, atol=1e-14)
assert "scipy.linalg" not in sys.modules, "the factorisations imported scipy.linalg after all"
from scipy.linalg import cython_lapack  # noqa: F401 - the name still imports
import scipy.linalg
assert np.allclose(scipy.linalg.cholesky(A, lower=True), np.linalg.cholesky(A), rtol=0, atol=1e-14)
print("ok")
"""


def test_factorisations_work_without_importing_scipy_linalg():
    run = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "ok"


def test_the_command_line_and_library_import_without_opencv():
    """``import camfit.cli.main`` (every command's start) loads no OpenCV: its import is ~65 ms that
    `camfit fit` never uses; the calibration writers and readers import it when they run."""
    code = ("import sys, camfit.cli.main; assert 'cv2' not in sys.modules, 'cv2 imported'; "
            "from camfit.calib._rectify import stereo_rectify; import numpy as np; "
            "K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]); "
            "r = stereo_rectify(K, np.zeros(5), K, np.zeros(5), (640, 480), np.eye(3), np.array([-0.1, 0, 0])); "
            "assert 'cv2' in sys.modules; print('ok')")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "ok"
