"""The README's tour, step by step, in a fresh process: the child of ``bench_compile`` (``_compile.py``).

Run as a script (``python camfit/bench/_tour.py OUT.json``, with ``JAX_LOG_COMPILES=1``), so that nothing of
camfit or JAX is imported before the tour's own ``import camfit``: this file imports only the standard library
at its top.
"""

from __future__ import annotations

import json
import logging
import re
import sys
import time
from pathlib import Path

TOUR_STEPS = ("import", "prepare", "fit", "fit_params", "grad", "grad_again")

_LOG = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation of) (\S+).*? in ([0-9.e+-]+) sec")
_KIND = {"tracing": "trace_s", "jaxpr to MLIR module conversion": "lower_s", "XLA compilation of": "compile_s"}


class _Programs(logging.Handler):
    """Collects ``jax_log_compiles``' records: per step, each program's trace/lower/compile seconds."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.step, self.records, self.hits = "import", [], {}

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Persistent compilation cache hit"):
            self.hits[self.step] = self.hits.get(self.step, 0) + 1
            return
        m = _LOG.match(msg)
        if m:
            self.records.append((self.step, _KIND[m.group(1)], m.group(2), float(m.group(3))))


def _tour(handler: _Programs) -> dict:
    """The README's tour, step by step: {step: wall seconds}."""
    wall = {}
    t0 = time.perf_counter()
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import camfit

    wall["import"] = time.perf_counter() - t0

    def step(name, fn):
        handler.step = name
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        wall[name] = time.perf_counter() - t
        return out

    def prepare():
        T = camfit.look_at(np.array([0.0, 1.6, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        fr = camfit.make_frustum(l=-0.11, r=0.09, b=-0.08, t=0.075, n=-0.1, f=-100.0)
        pts = np.random.default_rng(0).normal(size=(100, 3)) * 0.3 + [0.0, 1.0, 0.0]
        return [pts] + [camfit.project(pts, T, fr, (640, 480), ipd=0.064, which=e).pixels for e in ("left", "right")]

    points, left, right = step("prepare", prepare)
    obs = [dict(eye=e, rig_pose=0, point_index=list(range(100)), pixels=np.asarray(px).tolist())
           for e, px in (("left", left), ("right", right))]
    model = camfit.FitModel(stereo="ipd")
    step("fit", lambda: camfit.fit(camfit.make_problem(points, obs[:1], (640, 480)), model).rms_px)
    prob = camfit.make_problem(points, obs, (640, 480))
    step("fit_params", lambda: camfit.fit_params(prob, model))
    px = jax.numpy.asarray(prob.pixels)
    step("grad", lambda: jax.grad(lambda p: camfit.fit_params(prob, model, pixels=p)["ipd"])(px))
    step("grad_again", lambda: jax.grad(lambda p: camfit.fit_params(prob, model, pixels=p)["ipd"])(px))
    handler.step = "done"
    return wall


def _child(out: str) -> None:
    """The tour in this fresh process; its record as JSON into ``out``."""
    handler = _Programs()
    for name in ("jax._src.dispatch", "jax._src.interpreters.pxla", "jax._src.pjit", "jax._src.compiler"):
        lg = logging.getLogger(name)
        lg.addHandler(handler)
        lg.setLevel(logging.DEBUG)
        lg.propagate = False
    wall = _tour(handler)
    steps = {}
    for name in TOUR_STEPS:
        rows = [r for r in handler.records if r[0] == name]
        progs = {}
        for _, kind, prog, sec in rows:
            progs.setdefault(prog, {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0, "count": 0})
            progs[prog][kind] += sec
            progs[prog]["count"] += kind == "compile_s"
        steps[name] = {"wall_s": round(wall[name], 4),
                       "programs_compiled": sum(k == "compile_s" for _, k, _, _ in rows),
                       "cache_hits": handler.hits.get(name, 0),
                       **{k: round(sum(s for _, kk, _, s in rows if kk == k), 4)
                          for k in ("trace_s", "lower_s", "compile_s")},
                       "largest": sorted(({"program": p, **{k: round(v, 4) if k != "count" else v
                                                            for k, v in d.items()}}
                                          for p, d in progs.items()),
                                         key=lambda d: -(d["trace_s"] + d["lower_s"] + d["compile_s"]))[:5]}
    Path(out).write_text(json.dumps(steps))


if __name__ == "__main__":
    _child(sys.argv[1])
