"""A pytest plugin: per test file and per program, how often JAX compiled and the seconds of tracing, lowering and
compiling (from jax_log_compiles). Use: `JAXLOG_PRINT=25 PYTHONPATH=benchmarks python -m pytest -n 0 -p jaxlog_plugin FILE`;
each worker writes /tmp/prof/log_<worker>.json."""
import collections, json, logging, os, re, time
import pytest
PAT = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation of) (?:jit\()?(\S+?)\)? (?:for jit )?in ([\d.e-]+) sec")
stats = collections.defaultdict(lambda: [0, 0.0, 0.0, 0.0])  # count, trace, lower, compile
per_file = collections.defaultdict(lambda: [0.0, 0.0, 0.0, 0.0])  # trace, lower, compile, cpu
per_file_prog = collections.defaultdict(lambda: [0, 0.0, 0.0, 0.0])  # (file|program): count, trace, lower, compile
current = {"file": None}
class H(logging.Handler):
    def emit(self, rec):
        m = PAT.search(rec.getMessage())
        if not m: return
        kind, name, t = m.group(1), m.group(2), float(m.group(3))
        i = 1 if kind.startswith("tracing") else 2 if kind.startswith("jaxpr") else 3
        s = stats[name]; s[i] += t
        if i == 3: s[0] += 1
        if current["file"]:
            per_file[current["file"]][i - 1] += t
            q = per_file_prog[current["file"] + "|" + name]; q[i] += t
            if i == 3: q[0] += 1
def pytest_configure(config):
    import jax
    jax.config.update("jax_log_compiles", True)
    h = H(); h.setLevel(logging.DEBUG)
    for n in ("jax._src.interpreters.pxla", "jax._src.dispatch", "jax._src.pjit", "jax._src.compiler", "jax"):
        lg = logging.getLogger(n); lg.addHandler(h); lg.setLevel(logging.DEBUG); lg.propagate = False
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    current["file"] = item.nodeid.split("::")[0]
    t = time.process_time()
    yield
    per_file[current["file"]][3] += time.process_time() - t
def pytest_unconfigure(config):
    if os.environ.get("JAXLOG_PRINT"):
        rows = sorted(per_file_prog.items(), key=lambda x: -(x[1][1] + x[1][2] + x[1][3]))[:int(os.environ["JAXLOG_PRINT"])]
        print("\n[jaxlog] count trace lower compile  file|program")
        for k, v in rows:
            print(f"[jaxlog] {v[0]:5d} {v[1]:6.2f} {v[2]:6.2f} {v[3]:6.2f}  {k}")
    w = os.environ.get("PYTEST_XDIST_WORKER", "main")
    os.makedirs("/tmp/prof", exist_ok=True)
    with open(f"/tmp/prof/log_{w}.json", "w") as f:
        json.dump({"programs": stats, "files": per_file, "file_programs": per_file_prog}, f)
