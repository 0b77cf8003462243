"""The command line's persistent compilation cache: the first run fills it, the second compiles nothing new."""

import json
import os
import subprocess
import sys

SCENE = {
    "image_size": [640, 480],
    "eye": {"position": [0.1, 1.6, 2.0], "look_at": {"target": [0.0, 1.0, 0.0], "up": [0.0, 1.0, 0.0]}},
    "frustum": {"l": -0.1, "r": 0.12, "b": -0.08, "t": 0.09, "n": -0.1, "f": -100.0},
    "ipd": 0.064, "which": "left",
    "points": [[0.0, 1.0, 0.0], [0.2, 1.1, -0.3], [-0.3, 0.8, 0.4]],
}


def _run(args, env):
    return subprocess.run([sys.executable, "-m", "camfit.cli.main", *args], capture_output=True, text=True,
                          env=env, timeout=300)


def _files(d):
    return {os.path.join(r, f) for r, _, fs in os.walk(d) for f in fs}


def test_second_run_compiles_nothing_and_no_cache_writes_nothing(tmp_path):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(SCENE))
    env = {k: v for k, v in os.environ.items() if k not in ("CAMFIT_NO_CACHE", "CAMFIT_CACHE_DIR")}
    cache = tmp_path / "cache"
    first = _run(["--cache-dir", str(cache), "project", str(scene)], env)
    assert first.returncode == 0, first.stderr
    after_first = _files(cache)
    assert after_first, "the first run wrote no compiled program into --cache-dir"
    second = _run(["--cache-dir", str(cache), "project", str(scene)], env)
    assert second.returncode == 0, second.stderr
    assert second.stdout == first.stdout
    # Every program of the second run came from the cache: no new entry was written.
    assert _files(cache) == after_first
    # --no-cache leaves a fresh folder untouched (JAX_COMPILATION_CACHE_DIR unset in the child as well).
    other = tmp_path / "other"
    env2 = dict(env, CAMFIT_CACHE_DIR=str(other))
    off = _run(["--no-cache", "project", str(scene)], env2)
    assert off.returncode == 0, off.stderr
    assert not other.exists() or not _files(other)


def test_fit_second_run_traces_and_compiles_nothing(tmp_path):
    """`camfit fit` twice on one problem: the second run finds its traced program (camfit-traced/) and its
    compiled ones in the cache, writes nothing new, and prints the same fit."""
    env = {k: v for k, v in os.environ.items() if k not in ("CAMFIT_NO_CACHE", "CAMFIT_CACHE_DIR")}
    cache = tmp_path / "cache"
    synth = _run(["--no-cache", "synth", "stereo-rig", "--poses", "1", "--seed", "4", "-o", str(tmp_path / "d")], env)
    assert synth.returncode == 0, synth.stderr
    args = ["--cache-dir", str(cache), "fit", str(tmp_path / "d" / "PROBLEM.json"), "--json"]
    first = _run(args, env)
    assert first.returncode == 0, first.stderr
    after_first = _files(cache)
    assert any("camfit-traced" in f for f in after_first)
    second = _run(args, env)
    assert second.returncode == 0, second.stderr
    assert _files(cache) == after_first
    assert json.loads(second.stdout)["parameters"] == json.loads(first.stdout)["parameters"]


PYTHON_USER = """
import sys
import numpy as np
import camfit
T = camfit.look_at(np.array([0.0, 1.6, 2.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
fr = camfit.make_frustum(-0.1, 0.1, -0.08, 0.08, -0.1, -100.0)
print(np.asarray(camfit.project(np.array([[0.0, 0.1, 0.0]]), T, fr, (640, 480)).pixels).tolist())
import jax
print(jax.config.jax_compilation_cache_dir)
"""


def _python(code, env):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)


def test_python_users_get_the_cache_by_default_and_the_same_switches(tmp_path):
    """`import camfit` turns JAX's persistent cache on in CAMFIT_CACHE_DIR (a second process writes nothing new
    and prints the same pixels); CAMFIT_NO_CACHE=1 leaves it off; a folder the user gave JAX first is kept."""
    env = {k: v for k, v in os.environ.items() if k not in ("CAMFIT_NO_CACHE", "CAMFIT_CACHE_DIR")}
    cache = tmp_path / "cache"
    first = _python(PYTHON_USER, dict(env, CAMFIT_CACHE_DIR=str(cache)))
    assert first.returncode == 0, first.stderr
    assert first.stdout.splitlines()[1] == str(cache)
    after_first = _files(cache)
    assert after_first, "import camfit wrote no compiled program into CAMFIT_CACHE_DIR"
    second = _python(PYTHON_USER, dict(env, CAMFIT_CACHE_DIR=str(cache)))
    assert second.returncode == 0, second.stderr
    assert second.stdout == first.stdout and _files(cache) == after_first
    off = tmp_path / "off"
    res = _python(PYTHON_USER, dict(env, CAMFIT_CACHE_DIR=str(off), CAMFIT_NO_CACHE="1"))
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[1] == "None" and not off.exists()
    mine = tmp_path / "mine"
    code = f"import jax; jax.config.update('jax_compilation_cache_dir', {str(mine)!r})\n" + PYTHON_USER
    res = _python(code, dict(env, CAMFIT_CACHE_DIR=str(off)))
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[1] == str(mine) and not off.exists()


def test_a_fits_tier_up_compiles_its_stages_again_with_the_same_answer(monkeypatch):
    """The tier-up (``_compile_cache.TIER_UP_CALLS``): that call of one structure's fit in a process compiles its
    four stages (start, solve, report, poses), first compiled quickly, again for running often, in a worker
    thread, and marks them in the cache. The answer after it equals the first's (the stages' optimisation changes
    rounding only), and once marked, a program made again from the cache compiles those stages so at once
    (nothing left to compile again)."""
    import numpy as np

    import camfit
    from camfit import _compile_cache as cc

    monkeypatch.setenv("CAMFIT_TIER_UP", "1")
    monkeypatch.setattr(cc, "_TIER_UP", [True])   # whatever an earlier test in this worker left
    rng = np.random.default_rng(27)
    pts = rng.uniform(-0.5, 0.5, (17, 3)) + [0.0, 1.0, 0.0]
    fr = camfit.make_frustum(-0.1, 0.12, -0.08, 0.09, -0.1, -100.0)
    obs = []
    for k in range(3):
        T = camfit.look_at(np.array([0.3 * k - 0.3, 1.5, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        px = np.asarray(camfit.project(pts, T, fr, (640, 480)).pixels) + rng.normal(0, 0.3, (17, 2))
        obs.append(dict(eye="mono", rig_pose=k, point_index=list(range(17)), pixels=px.tolist()))
    prob = camfit.make_problem(pts, obs, (640, 480))
    marks = lambda: set((cc.persistent_cache_dir() / "camfit-traced").glob("*.often"))   # noqa: E731
    before = marks()
    first = camfit.fit(prob)
    for _ in range(cc.TIER_UP_CALLS - 2):
        camfit.fit(prob)
    assert marks() == before
    third = camfit.fit(prob)
    cc.wait_for_tier_up()   # it compiles in a worker thread
    assert len(marks() - before) == 4
    np.testing.assert_allclose(third.theta, first.theta, rtol=1e-9, atol=1e-12)
    assert abs(third.rms_px - first.rms_px) <= 1e-9 * first.rms_px
    staged = [c for c in cc._EXPORTS.values() if isinstance(c, cc._StagedCall) and c.calls >= cc.TIER_UP_CALLS]
    assert staged and all(low is None for low in staged[-1].lowered)
    monkeypatch.setattr(cc, "_EXPORTS", {})   # this process's programs gone: made again from the cache
    monkeypatch.setattr(cc, "_STAGES", {})
    again = camfit.fit(prob)
    fresh = [c for c in cc._EXPORTS.values() if isinstance(c, cc._StagedCall)]
    assert len(fresh) == 1 and all(low is None for low in fresh[0].lowered)
    np.testing.assert_allclose(again.theta, third.theta, rtol=1e-12, atol=1e-14)


def test_the_global_cache_dir_is_not_overwritten_by_a_benchs_own():
    """``camfit --cache-dir D bench fit``: D is the command's cache folder; the bench's own ``--cache-dir`` (its
    opt-in folder) had the same destination and its default None replaced D."""
    from camfit.cli.main import build_parser

    args = build_parser("bench").parse_args(["--cache-dir", "D", "bench", "fit"])
    assert args.main_cache_dir == "D" and args.cache_dir is None
    args = build_parser("fit").parse_args(["--cache-dir", "D", "fit", "P.json"])
    assert args.main_cache_dir == "D"


def test_the_collector_is_off_while_a_program_is_made_and_as_it_was_after(tmp_path, monkeypatch):
    """``gc_paused``: while ``call_traced_once`` traces a program, Python's cyclic collector is off; after it, it is
    as it was before (on, or off where the caller had turned it off), and a pause inside a pause ends with the
    outer one."""
    import gc

    import jax
    import jax.numpy as jnp
    import numpy as np

    from camfit import _compile_cache as cc

    # A folder of this test's own for the traced programs (also where the suite runs with CAMFIT_NO_CACHE=1,
    # where call_traced_once would otherwise be the function's own call).
    monkeypatch.setattr(cc, "persistent_cache_dir", lambda: tmp_path)
    seen = []

    @jax.jit
    def f(x):
        seen.append(gc.isenabled())   # at trace time
        return jnp.sin(x) * 2.0

    assert gc.isenabled()
    x = np.linspace(0.0, 1.0, 7)
    out = cc.call_traced_once(f, cc.program_key("test_gc_paused", 1), x)
    np.testing.assert_allclose(np.asarray(out), np.sin(x) * 2.0, rtol=1e-15)
    assert seen == [False] and gc.isenabled()
    gc.disable()
    try:
        cc.call_traced_once(f, cc.program_key("test_gc_paused", 2), x[:5])
        assert seen == [False, False] and not gc.isenabled()
    finally:
        gc.enable()
    with cc.gc_paused():
        with cc.gc_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled()
