"""The README tour's import and first ``camfit.fit`` (100 points, one eye) in this fresh process: wall seconds and
the CPU seconds of the main thread and of the whole process during the fit. Run each variant in its own process
with an empty cache, interleaved, e.g. for two trees A and B:
``for r in 1 2 3 4 5 6 7 8; do for t in A B; do CAMFIT_CACHE_DIR=$(mktemp -d) PYTHONPATH=$t python
benchmarks/first_fit.py $t; done; done``.

``SOLVE_OPT=N`` compiles the programs that run often (the solver's loop) at XLA's backend optimisation N.
"""
import os
import sys
import time

t0, c0 = time.perf_counter(), time.thread_time()
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import camfit  # noqa: E402

if os.environ.get("SOLVE_OPT"):
    import camfit._compile_cache as cc

    _options = cc.program_options

    def _patched(runs):
        opts = dict(_options(runs))
        if runs == "often":
            opts["xla_backend_optimization_level"] = int(os.environ["SOLVE_OPT"])
        return opts

    cc.program_options = _patched
t1, c1 = time.perf_counter(), time.thread_time()
T = camfit.look_at(np.array([0.0, 1.6, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
fr = camfit.make_frustum(l=-0.11, r=0.09, b=-0.08, t=0.075, n=-0.1, f=-100.0)
pts = np.random.default_rng(0).normal(size=(100, 3)) * 0.3 + [0.0, 1.0, 0.0]
left = camfit.project(pts, T, fr, (640, 480), ipd=0.064, which="left").pixels
obs = [dict(eye="left", rig_pose=0, point_index=list(range(100)), pixels=np.asarray(left).tolist())]
model = camfit.FitModel(stereo="ipd")
t2, c2, p2 = time.perf_counter(), time.thread_time(), time.process_time()
camfit.fit(camfit.make_problem(pts, obs, (640, 480)), model)
t3, c3, p3 = time.perf_counter(), time.thread_time(), time.process_time()
print(f"{' '.join(sys.argv[1:])} import {t1 - t0:.2f} (main cpu {c1 - c0:.2f}) fit {t3 - t2:.2f} (main cpu "
      f"{c3 - c2:.2f}, process cpu {p3 - p2:.2f}) import+fit {t1 - t0 + t3 - t2:.2f}")
os._exit(0)   # not timed: the exit's teardown
