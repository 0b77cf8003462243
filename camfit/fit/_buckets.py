"""Shape buckets: a problem padded so that problems of other sizes share its compiled program.

The fit's program is specialised to its structure (which point each observation sees, in which image).
``bucketed_problem`` rewrites a problem so that its structure depends only on the images (their eyes and
rig poses), the image size, depth and planarity, and one bucketed observation count per image
(``bucket_size(…, per_octave=4)``: at most a quarter of padding): every image's observations padded to that
count with copies of its first observation at weight 0, and each observation carrying its own copy of its
point (the points are data to the fitter, never parameters). Two problems with the same images whose
largest images hold, say, 49 and 54 points then run one program, compiled (or read from the persistent
cache) once. Weight-0 rows change no sum, so the fit is that of the problem itself.
"""

from __future__ import annotations

import functools

import numpy as np

from .._compile_cache import bucket_size
from ._problem import FitProblem, FitStructure

LEAST_ROWS = 8   # the smallest bucket of observations per image


def bucketed_problem(problem: FitProblem) -> tuple[FitProblem, np.ndarray]:
    """(the padded problem, ``where`` (M,): the row of the padded problem holding each observation).

    The padded problem always carries weights (the problem's, or 1, and 0 on the padding rows)."""
    st = problem.structure
    sb, src, real, where, pidx = _plan(st)
    w = np.ones(st.n_obs) if problem.weights is None else np.asarray(problem.weights, np.float64)
    depth = None if problem.depth is None else np.asarray(problem.depth)[src]
    dmask = None if problem.depth_mask is None else np.asarray(problem.depth_mask)[src] & real
    pb = FitProblem(sb, np.asarray(problem.points)[pidx], np.asarray(problem.pixels)[src],
                    depth, dmask, np.where(real, w[src], 0.0))
    return pb, where


@functools.lru_cache(maxsize=64)
def _plan(st: FitStructure):
    """(padded structure, src (I·n,): the observation each padded row copies, real (I·n,): not padding,
    where (M,), pidx (I·n,): the point of each padded row), computed once per structure."""
    obs_img = np.array(st.obs_image)
    rows = [np.nonzero(obs_img == i)[0] for i in range(st.n_images)]
    n = bucket_size(max(len(r) for r in rows), LEAST_ROWS, per_octave=4)
    src = np.concatenate([np.concatenate([r, np.full(n - len(r), r[0])]) for r in rows])
    real = np.zeros(st.n_images * n, bool)
    where = np.empty(st.n_obs, int)
    for i, r in enumerate(rows):
        real[i * n:i * n + len(r)] = True
        where[r] = i * n + np.arange(len(r))
    m = st.n_images * n
    sb = FitStructure(st.image_size, m, st.n_poses, st.image_eye, st.image_pose, tuple(range(m)),
                      tuple(np.repeat(np.arange(st.n_images), n).tolist()), st.has_depth, st.planar)
    pidx = np.array(st.obs_point)[src]
    for a in (src, real, where, pidx):
        a.setflags(write=False)
    return sb, src, real, where, pidx
