"""The LAPACK preload of ``import camfit`` and the command line (``camfit/_compile_cache.preload_lapack``): JAX's CPU
factorisations work from the two extension modules loaded by file, without importing the package ``scipy.linalg``,
and scipy.linalg works as usual when imported afterwards, the two modules its attributes. In a fresh interpreter (the preload acts on ``sys.modules``). And the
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
# As after a plain import of scipy.linalg: the two modules are its attributes (code reads their __pyx_capi__).
assert scipy.linalg.cython_lapack is sys.modules["scipy.linalg.cython_lapack"] is cython_lapack
assert "dpotrf" in scipy.linalg.cython_lapack.__pyx_capi__ and "dgemm" in scipy.linalg.cython_blas.__pyx_capi__
assert not any(type(f).__name__ == "_LinalgAttributes" for f in sys.meta_path), "the finder stays after its import"
print("ok")
"""

IMPORT_CAMFIT = r"""
import sys
import jax
jax.config.update("jax_enable_x64", True)
import camfit
from camfit._compile_cache import LAPACK_MODULES
assert all(m in sys.modules for m in LAPACK_MODULES) and "scipy.linalg" not in sys.modules
import numpy as np
fr = camfit.make_frustum(-0.1, 0.1, -0.075, 0.075, -0.1, -100.0)
T = camfit.look_at(np.array([0.0, 0.0, 2.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
pts = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3))
px = np.asarray(camfit.project(pts, T, fr, (640, 480)).pixels)
prob = camfit.make_problem(pts, [dict(eye="mono", rig_pose=0, point_index=list(range(20)), pixels=px.tolist())],
                           (640, 480))
res = camfit.fit(prob)
assert res.rms_px < 1e-6, res.rms_px
assert "scipy.linalg" not in sys.modules, "the fit imported scipy.linalg"
import scipy.linalg
assert hasattr(scipy.linalg, "cython_blas") and hasattr(scipy.linalg, "cython_lapack")
print("ok")
"""


def test_factorisations_work_without_importing_scipy_linalg():
    run = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "ok"


def test_import_camfit_preloads_them_and_a_fit_needs_no_scipy_linalg(tmp_path):
    """``import camfit`` preloads the two modules: its first fit (a noise-free one, at the truth) lowers its
    factorisations without importing scipy.linalg, which a later import then gives its usual attributes."""
    import os

    env = dict(os.environ, CAMFIT_CACHE_DIR=str(tmp_path / "cache"))
    run = subprocess.run([sys.executable, "-c", IMPORT_CAMFIT], capture_output=True, text=True, timeout=300,
                         env=env)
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
