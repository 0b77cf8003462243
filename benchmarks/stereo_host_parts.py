"""Where a warm ``calibrate_stereo`` call on OpenCV's 13 sample pairs spends its milliseconds: the whole call and the
host parts (the views' checks, the dispatch), after the tier-up. ``python benchmarks/stereo_host_parts.py``; run trees
alternately (``PYTHONPATH=TREE``): the machine drifts."""
import time, os
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import camfit
from camfit.calib import calibrate_stereo
import camfit.calib._stereo_fast as sf
from camfit.bench._bench import stereo_corners_default, _stereo_views, best_of
from camfit._compile_cache import wait_for_tier_up
obj, size, names, L, R = _stereo_views(stereo_corners_default())
f = lambda: jax.block_until_ready(calibrate_stereo(obj, L, R, size))
for _ in range(12): f()
wait_for_tier_up()
acc = {}
def wrap(mod, name):
    g = getattr(mod, name)
    def w(*a, **k):
        t = time.perf_counter(); r = g(*a, **k); acc[name] = acc.get(name, 0) + time.perf_counter() - t; return r
    setattr(mod, name, w)
for n in ("_refuse_bad_views", "_check_seen", "_calibrate", "_checked_board"):
    wrap(sf, n)
N = 40
t = time.perf_counter()
for _ in range(N): f()
tot = (time.perf_counter() - t) / N
print("per call ms", round(tot * 1e3, 3), {k: round(v / N * 1e3, 3) for k, v in acc.items()})
# the dispatch alone (no block): how long does _calibrate take to return
os._exit(0)
