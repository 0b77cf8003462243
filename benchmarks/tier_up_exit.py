"""What the tier-up costs a short script: 10 fits of ``camfit bench fit``'s mono board in this process, then exit.
Time the whole process, with and without the tier-up, each with an empty cache, interleaved:
``CAMFIT_TIER_UP=1|0 CAMFIT_CACHE_DIR=$(mktemp -d) /usr/bin/time -f %e python benchmarks/tier_up_exit.py``."""
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from camfit.bench._bench_fit import MONO_DIST, _problem, _views  # noqa: E402
from camfit.fit import FitModel, fit  # noqa: E402

obj, views = _views(np.random.default_rng(5), 13, ("mono",), 0.3, dist=MONO_DIST)
prob, model = _problem(obj, views, ("mono",)), FitModel(stereo="mono", distortion="radtan5")
t = time.perf_counter()
for _ in range(10):
    fit(prob, model)
print(f"10 fits {time.perf_counter() - t:.2f} s")
