"""Per-stage run times of a warm ``camfit.fit`` of ``camfit bench fit``'s mono board (13 views, radtan5): the first
fit's seconds (its compilation), then the minimum and median of 40 warm fits and each stage's median run time
(``block_until_ready`` after each). Run each variant in its own process with an empty cache
(``CAMFIT_CACHE_DIR=$(mktemp -d) python benchmarks/stage_times.py MODE``), interleaved.

MODE: ``default`` (the run-once stages at optimisation 0; the tier-up, if on, is waited for before timing), ``o2``
(every stage compiled with the options of a program that runs often). ``CAMFIT_TIER_UP=0`` turns the tier-up off.
"""
import sys
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import camfit._compile_cache as cc  # noqa: E402
import camfit.bench._bench_fit as bf  # noqa: E402
from camfit.fit import FitModel, fit  # noqa: E402

MODE = sys.argv[1] if len(sys.argv) > 1 else "default"
if MODE == "o2":
    _options = cc.program_options
    cc.program_options = lambda runs: _options("often")

rng = np.random.default_rng(0)
for n in (3, 20):   # the draws bench_fit makes before its mono board
    bf._views(rng, n, ("left", "right"), 0.3)
obj, views = bf._views(rng, 13, ("mono",), 0.3, dist=bf.MONO_DIST)
prob, model = bf._problem(obj, views, ("mono",)), FitModel(stereo="mono", distortion="radtan5")
t = time.perf_counter()
fit(prob, model)
cold = time.perf_counter() - t
for _ in range(cc.TIER_UP_CALLS):
    fit(prob, model)
cc.wait_for_tier_up()
walls = []
for _ in range(40):
    t = time.perf_counter()
    fit(prob, model)
    walls.append(time.perf_counter() - t)
stage_s: dict = {}


def _timed(stages, args):
    outs = ()
    for k, stage in enumerate(stages):
        t0 = time.perf_counter()
        outs += (jax.block_until_ready(stage(args, outs)),)
        stage_s.setdefault(k, []).append(time.perf_counter() - t0)
    return outs


cc._run_chain = _timed
for _ in range(40):
    fit(prob, model)
print(f"{MODE}: cold {cold:.2f} s, warm min / median {1e3 * min(walls):.2f} / {1e3 * np.median(walls):.2f} ms, "
      "stages (start, solve, report, poses) ms: "
      + ", ".join(f"{1e3 * np.median(v):.3f}" for _, v in sorted(stage_s.items())))
