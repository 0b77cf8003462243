"""A loop of N fits of ``camfit bench fit``'s mono board (13 views, radtan5) in a fresh process: the first fit's
seconds, then the seconds of the calls after it, in all and per block of 10 calls. Run each tree in its own
process with an empty cache, interleaved: ``CAMFIT_CACHE_DIR=$(mktemp -d) python benchmarks/loop_fits.py 200``."""
import sys
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from camfit.bench._bench_fit import MONO_DIST, _problem, _views  # noqa: E402
from camfit.fit import FitModel, fit  # noqa: E402

N = int(sys.argv[1]) if len(sys.argv) > 1 else 200
obj, views = _views(np.random.default_rng(5), 13, ("mono",), 0.3, dist=MONO_DIST)
prob, model = _problem(obj, views, ("mono",)), FitModel(stereo="mono", distortion="radtan5")
t = time.perf_counter()
fit(prob, model)
first = time.perf_counter() - t
blocks, t0 = [], time.perf_counter()
for k in range(1, N):
    t = time.perf_counter()
    fit(prob, model)
    if k % 10 == 0:
        blocks.append(time.perf_counter())
rest = time.perf_counter() - t0
edges = [t0] + blocks
per = [1e3 * (b - a) / 10 for a, b in zip(edges, edges[1:])]
print(f"{' '.join(sys.argv[2:])} first {first:.2f} s, the other {N - 1} calls {rest:.2f} s; ms per call by block of 10: "
      + " ".join(f"{p:.1f}" for p in per[:12]) + f" … last {per[-1]:.1f}")
