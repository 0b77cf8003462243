"""Seconds Python's cyclic garbage collector takes in the README tour's first fit, first ``fit_params`` and first
``jax.grad`` of this fresh process (``gc.callbacks``), with each step's wall time. Run each tree in its own process
with an empty cache, e.g. ``CAMFIT_CACHE_DIR=$(mktemp -d) PYTHONPATH=TREE python benchmarks/gc_time.py``."""
import gc, time, os, sys
T = {"n": 0, "t": 0.0, "gen2": 0, "t2": 0.0}
_s = [0.0]
def cb(phase, info):
    if phase == "start": _s[0] = time.perf_counter()
    else:
        d = time.perf_counter() - _s[0]; T["n"] += 1; T["t"] += d
        if info["generation"] == 2: T["gen2"] += 1; T["t2"] += d
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np, camfit
T0 = camfit.look_at(np.array([0.0, 1.6, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
fr = camfit.make_frustum(l=-0.11, r=0.09, b=-0.08, t=0.075, n=-0.1, f=-100.0)
pts = np.random.default_rng(0).normal(size=(100, 3)) * 0.3 + [0.0, 1.0, 0.0]
px = [camfit.project(pts, T0, fr, (640, 480), ipd=0.064, which=e).pixels for e in ("left", "right")]
obs = [dict(eye=e, rig_pose=0, point_index=list(range(100)), pixels=np.asarray(p).tolist()) for e, p in zip(("left","right"), px)]
model = camfit.FitModel(stereo="ipd")
gc.callbacks.append(cb)
t = time.perf_counter()
camfit.fit(camfit.make_problem(pts, obs[:1], (640, 480)), model)
print("fit", round(time.perf_counter()-t, 2), {k: round(v, 3) for k, v in T.items()})
T.update(n=0, t=0.0, gen2=0, t2=0.0)
prob = camfit.make_problem(pts, obs, (640, 480)); t = time.perf_counter()
camfit.fit_params(prob, model)
print("fit_params", round(time.perf_counter()-t, 2), {k: round(v, 3) for k, v in T.items()})
T.update(n=0, t=0.0, gen2=0, t2=0.0); t = time.perf_counter()
pj = jax.numpy.asarray(prob.pixels)
jax.grad(lambda p: camfit.fit_params(prob, model, pixels=p)["ipd"])(pj)
print("grad", round(time.perf_counter()-t, 2), {k: round(v, 3) for k, v in T.items()})
os._exit(0)
