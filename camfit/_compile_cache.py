"""Compilation: JAX's persistent compilation cache, and XLA options for a quick first answer.

It is on by default, for the command line and for Python users alike (``import camfit`` turns it on,
``enable_default_cache``), so a second process compiles nothing camfit compiled before: in
``$CAMFIT_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/camfit/jax`` (``~/.cache/camfit/jax``).
``CAMFIT_NO_CACHE=1`` (or ``camfit --no-cache …``) turns it off; ``camfit --cache-dir DIR …`` moves it. A
cache folder the user gave JAX before importing camfit (``jax_compilation_cache_dir``) is kept as it is.

``fast_compile_xla_flags()``: XLA CPU options that compile camfit's programs several times faster for a
somewhat slower run (BENCHMARKS.md, "First answer"). The one-shot commands of the CLI use them (the first
answer is the user's time); ``camfit bench`` and library users keep XLA's defaults.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import os
import threading
from pathlib import Path


def default_cache_dir() -> Path:
    """``$CAMFIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/camfit/jax``, else ``~/.cache/camfit/jax``."""
    env = os.environ.get("CAMFIT_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "camfit" / "jax"


def enable_persistent_cache(cache_dir=None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``cache_dir`` (default ``default_cache_dir()``).

    Every program is cached, however quick its compilation (JAX's default skips those under 1 s, which
    are most of camfit's). Returns the folder, or None when it cannot be created (the cache then stays off).
    """
    import jax

    path = Path(cache_dir).expanduser() if cache_dir else default_cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def cache_disabled_by_env() -> bool:
    """Whether ``CAMFIT_NO_CACHE`` is set to anything but empty or ``0``."""
    return os.environ.get("CAMFIT_NO_CACHE", "") not in ("", "0")


def enable_default_cache() -> Path | None:
    """``import camfit``'s default: the persistent cache in ``default_cache_dir()``, unless ``CAMFIT_NO_CACHE``
    says no or the user has given JAX a cache folder already (then that one is used as it is). Returns the
    folder in force, or None."""
    import jax

    if cache_disabled_by_env():
        return None
    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    return enable_persistent_cache()


def disable_persistent_cache() -> None:
    """Turn the persistent cache off again (``camfit --no-cache``), before anything is compiled."""
    import jax

    jax.config.update("jax_compilation_cache_dir", None)


def fast_compile_xla_flags() -> str:
    """XLA flags for quick compilation: no LLVM backend optimisation, and (on the jaxlib line where they
    were measured; XLA aborts on flags it does not know) the classic CPU emitters instead of fusion emitters
    and ``codegen_split()`` parts of code per program."""
    flags = "--xla_backend_optimization_level=0"
    if _classic_emitters_known():
        flags += f" --xla_cpu_use_fusion_emitters=false --xla_cpu_parallel_codegen_split_count={codegen_split()}"
    return flags


def codegen_split() -> int:
    """How many parts XLA's CPU compiler splits a program's code into: one per core this process may use (XLA's
    default of more only adds work on a machine of few cores: BENCHMARKS.md, "Session 26")."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):   # no affinity on this platform
        return max(1, os.cpu_count() or 1)


def program_options(runs: str) -> dict:
    """XLA options for one of camfit's own programs on the CPU (none elsewhere): ``runs="often"`` (a solver's
    loop: the classic CPU emitters only, which compile faster at the same speed), ``"once"`` (a fit's start and
    report, run once per call: also no LLVM backend optimisation); both with ``codegen_split()`` parts of code.
    BENCHMARKS.md, "First answer", measures both."""
    import jax

    if jax.default_backend() != "cpu" or not _classic_emitters_known():
        return {}
    opts = {"xla_cpu_use_fusion_emitters": False, "xla_cpu_parallel_codegen_split_count": codegen_split()}
    if runs == "once":
        opts["xla_backend_optimization_level"] = 0
    return opts


@functools.lru_cache(maxsize=1)
def _classic_emitters_known() -> bool:
    """Whether this jaxlib knows ``xla_cpu_use_fusion_emitters`` (the line it was measured on; XLA aborts on
    options it does not know)."""
    try:
        from importlib.metadata import version

        return version("jaxlib").startswith("0.10.")
    except Exception:  # noqa: BLE001 - no metadata: XLA's defaults
        return False


def use_fast_compile() -> bool:
    """Set ``XLA_FLAGS`` to ``fast_compile_xla_flags()`` unless the user set it or JAX's backend has started
    (the flags are read when it starts). Returns whether they are in force."""
    if os.environ.get("XLA_FLAGS"):
        return False
    from jax._src import xla_bridge

    if xla_bridge._backends:   # too late: the backend read XLA_FLAGS already
        return False
    os.environ["XLA_FLAGS"] = fast_compile_xla_flags()
    return True


LAPACK_MODULES = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def preload_lapack() -> bool:
    """Load the two extension modules that JAX's CPU LAPACK kernels take their function pointers from
    (``LAPACK_MODULES``) straight from their files, without running ``scipy.linalg``'s package: returns whether
    they are loaded.

    The first lowering of a program with a factorisation (every camfit fit: Cholesky, SVD) initialises
    JAX's LAPACK kernels, which imports those modules by name, and with them all of ``scipy.linalg``, a large
    part of a short command and of a script's first fit (BENCHMARKS.md). ``import camfit`` calls it (the
    command line's modules import camfit first). The package ``scipy.linalg``, if imported later, works as usual
    and gets the two as attributes (``_LinalgAttributes``).
    Does nothing where scipy.linalg is already imported, or where the files are not found.
    """
    import importlib.machinery
    import importlib.util
    import sys

    if "scipy.linalg" in sys.modules or all(m in sys.modules for m in LAPACK_MODULES):
        return all(m in sys.modules for m in LAPACK_MODULES)
    added = []
    try:
        spec = importlib.util.find_spec("scipy")
        if spec is None or not spec.submodule_search_locations:
            return False
        folder = Path(list(spec.submodule_search_locations)[0]) / "linalg"
        for name in LAPACK_MODULES:
            if name in sys.modules:
                continue
            leaf = name.rsplit(".", 1)[1]
            files = [folder / (leaf + s) for s in importlib.machinery.EXTENSION_SUFFIXES
                     if (folder / (leaf + s)).is_file()]
            if not files:
                raise ImportError(f"no file for {name}")
            sub = importlib.util.spec_from_file_location(name, files[0])
            mod = importlib.util.module_from_spec(sub)
            sub.loader.exec_module(mod)
            sys.modules[name] = mod
            added.append(name)
        if added:
            sys.meta_path.insert(0, _LinalgAttributes())
        return True
    except Exception:  # noqa: BLE001 - any surprise: leave it to JAX's own import
        for name in added:
            sys.modules.pop(name, None)
        return False


class _LinalgAttributes:
    """A finder on ``sys.meta_path`` for one import, ``scipy.linalg`` after ``preload_lapack``: the package is found
    and loaded as usual, then given the preloaded modules as its attributes ``cython_blas`` and ``cython_lapack``
    (the import system sets a submodule's attribute only where it loads the submodule, and Cython modules load
    once per process)."""

    def find_spec(self, name, path=None, target=None):
        import importlib.machinery
        import sys

        if name != "scipy.linalg":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        run = loader.exec_module

        def exec_module(module):
            run(module)
            for full in LAPACK_MODULES:
                if full in sys.modules:
                    setattr(module, full.rsplit(".", 1)[1], sys.modules[full])

        loader.exec_module = exec_module   # this spec's own loader only
        return spec


def bucket_size(n: int, least: int = 1, per_octave: int = 1) -> int:
    """The shape bucket of n items, at least ``least`` (pad with masked items to it, so that problems of
    different sizes share one compiled program): the next power of two, or with ``per_octave`` = k the next of
    k sizes evenly spaced in each octave (k = 4: …, 32, 40, 48, 56, 64, 80, …; at most 1/k of padding)."""
    n = max(int(n), 1)
    b = 1 << (n - 1).bit_length()
    if per_octave > 1 and b >= 2 * per_octave:
        step = b // (2 * per_octave)
        b = b // 2 + step * -(-(n - b // 2) // step)
    return max(int(least), b)


_GC_LOCK = threading.Lock()
_GC_PAUSES = [0, False]   # how many threads are making a program now; whether the collector was on before


@contextlib.contextmanager
def gc_paused():
    """Python's cyclic garbage collector off while camfit makes a program (JAX's tracing and lowering): they
    make hundreds of thousands of young objects, and each collection walks JAX's whole heap (BENCHMARKS.md,
    "Session 29"). Back as it was when the last thread leaves; the cycles made meanwhile are collected then."""
    with _GC_LOCK:
        if _GC_PAUSES[0] == 0:
            _GC_PAUSES[1] = gc.isenabled()
            gc.disable()
        _GC_PAUSES[0] += 1
    try:
        yield
    finally:
        with _GC_LOCK:
            _GC_PAUSES[0] -= 1
            if _GC_PAUSES[0] == 0 and _GC_PAUSES[1]:
                gc.enable()


_EXECUTABLES: dict = {}
_EXPORTS: dict = {}
_PENDING: dict = {}   # call_traced_once's look-up key -> the Future of a program prepare_traced_once is making
_STAGES: dict = {}     # (cache folder, a stage's ``_stage_ident``) -> (compiled, its output's spec, lowering or None)


def compiled_once(key: tuple, lower, compiler_options: dict | None = None, max_entries: int = 96):
    """The one in-process cache of compiled executables (the fast paths': fixed shapes and layouts).

    ``key`` names everything the executable depends on (start it with the caller's name); ``lower()``
    returns a ``jax.stages.Lowered``. ``compiler_options`` (XLA, e.g. CPU-only ones) fall back to XLA's
    defaults where this XLA does not know them.
    """
    fn = _EXECUTABLES.get(key)
    if fn is None:
        lowered = lower()
        if compiler_options:
            try:
                fn = lowered.compile(compiler_options=compiler_options)
            except Exception:  # noqa: BLE001 - an XLA without these options: compile with its defaults
                fn = lowered.compile()
        else:
            fn = lowered.compile()
        if len(_EXECUTABLES) >= max_entries:
            _EXECUTABLES.clear()
        _EXECUTABLES[key] = fn
    return fn


def persistent_cache_dir() -> Path | None:
    """The folder of the persistent compilation cache when it is on in this process, else None."""
    import jax

    d = jax.config.jax_compilation_cache_dir
    return Path(d) if d else None


class Stages:
    """A program in stages: each ``stages[k](args, prior)``, ``prior`` the tuple of the earlier stages' outputs.

    Called, it is one jitted program of the whole chain, returning every stage's output (a tuple). Through
    ``call_traced_once`` each stage is traced, stored and compiled on its own, and each compilation (XLA, which
    leaves Python free) runs in a thread while the next stage is traced: with an empty cache the first answer
    comes sooner by the time the stages' compilations overlap the tracing (BENCHMARKS.md).

    ``keys``: for each stage, a ``program_key`` of all that stage depends on besides the shapes and dtypes of
    the arguments and of the earlier stages' outputs, or None for the whole program's key. Two programs whose
    keys differ (another solver, another step limit) then trace and compile a stage with the same key once,
    in one process (and with the persistent cache, once at all).
    """

    def __init__(self, stages, runs: tuple[str, ...] | None = None, keys: tuple | None = None):
        import jax

        self.stages = tuple(stages)
        # How often each stage runs per call (``program_options``: without the tier-up, ``_compile_stage``); the
        # whole chain as one program takes the options of a program that runs often.
        self.runs = tuple(runs or ("often",) * len(self.stages))
        self.keys = tuple(keys or (None,) * len(self.stages))
        self._jitted = jax.jit(self._chain, compiler_options=program_options("often") or None)

    def _chain(self, *args):
        return _run_chain(self.stages, args)

    def __call__(self, *args):
        return self._jitted(*args)


def _run_chain(stages, args):
    """Each of ``stages`` called as ``stage(args, prior)``, ``prior`` the earlier ones' outputs: all outputs."""
    outs = ()
    for stage in stages:
        outs += (stage(args, outs),)
    return outs


def _spec(tree):
    import jax

    return jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(jax.numpy.shape(a), jax.numpy.result_type(a)), tree)


def _traced(fn, ident: str, cache: Path, spec):
    """The traced program of the jitted ``fn`` at ``spec``: loaded from ``cache`` by the digest of ``ident``, or
    traced and stored there. None where JAX cannot export it (no ``flatbuffers``, a type it cannot serialize)."""
    import hashlib

    from jax import export

    digest = hashlib.sha256(ident.encode()).hexdigest()[:40]
    path = cache / "camfit-traced" / f"{digest}.bin"
    if path.is_file():
        try:
            return export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 - a stale or damaged entry: trace again
            pass
    try:
        exp = export.export(fn)(*spec)
        blob = exp.serialize()
    except Exception:  # noqa: BLE001 - not exportable here
        return None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(blob)
        tmp.replace(path)
    except OSError:
        pass
    return exp


def _stage_ident(fn: Stages, k: int, key: str, tail: str, prior) -> str:
    """The identity of ``fn``'s stage k (its persistent entry's name, its in-process key): the program's key
    and ``tail`` (the arguments' spec, the versions), or the stage's own key, ``tail`` and the spec of the earlier
    stages' outputs (which another program with that stage may compute otherwise)."""
    if fn.keys[k] is None:
        return f"{key}{tail}|stage {k}/{len(fn.stages)}"
    return f"{fn.keys[k]}{tail}|after {prior}"


TIER_UP_CALLS = 10
"""The call of a staged program at which its stages (compiled at backend optimisation 0, for a quick first
answer: ``_compile_stage``) start compiling again, in a worker thread, with the options of a program that runs
often: a loop, not a tour. The process then runs them about twice as fast, and later processes load that
compilation from the cache at once. It costs one compilation per structure and cache (3–4 s of CPU here); a
process that ends before it is done waits at exit for the stage being compiled only (BENCHMARKS.md, sessions 27
and 28). Off in the one-shot CLI commands and where ``CAMFIT_TIER_UP=0``: each stage is then compiled as its
``Stages.runs`` says."""

_TIER_UP = [True]


def set_tier_up(on: bool) -> bool:
    """Turn the tier-up of ``TIER_UP_CALLS`` on or off for this process (the one-shot CLI commands turn it off);
    returns the setting it replaces."""
    was, _TIER_UP[0] = _TIER_UP[0], bool(on)
    return was


def tier_up_enabled() -> bool:
    return _TIER_UP[0] and os.environ.get("CAMFIT_TIER_UP", "1") != "0"


def _tier_marker(cache: Path, ident: str) -> Path:
    """The file that says a stage was compiled again for running often, under these XLA flags."""
    import hashlib

    digest = hashlib.sha256(f"{ident}|{os.environ.get('XLA_FLAGS', '')}".encode()).hexdigest()[:40]
    return cache / "camfit-traced" / f"{digest}.often"


_TIER_LOCK = threading.Lock()   # one tier-up compiles at a time
_TIER_PENDING: list = []        # the tier-up's threads


def wait_for_tier_up() -> None:
    """Wait until the tier-up's compilations started so far are done and in use (a benchmark, before it times)."""
    for t in list(_TIER_PENDING):
        t.join()


class _StagedCall:
    """A staged program's stages, compiled, called in turn. At its ``TIER_UP_CALLS``-th call the stages first
    compiled quickly (``_compile_stage``) are compiled again from their kept lowerings for running often, in a
    thread of its own, and used from the call after each compilation ends (``_tier_up``): no call waits for it."""

    def __init__(self, compiled: list, lowered: list, idents: list, cache: Path, order: list):
        self.compiled, self.lowered, self.idents, self.cache = compiled, lowered, idents, cache
        self.order = order   # the tier-up's: the stages that run often (a solver's loop) first
        self.calls = 0

    def __call__(self, *args):
        self.calls += 1
        if self.calls == TIER_UP_CALLS and tier_up_enabled() and any(low is not None for low in self.lowered):
            # A thread of threading's own (not an executor's): at exit Python stops the main thread before it
            # joins such threads, and ``_tier_up`` sees that between two stages.
            thread = threading.Thread(target=self._tier_up, name="camfit-tier-up")
            _TIER_PENDING[:] = [t for t in _TIER_PENDING if t.is_alive()] + [thread]
            thread.start()
        return _run_chain(self.compiled, args)

    def _tier_up(self):
        with _TIER_LOCK:
            for k in self.order:
                low = self.lowered[k]
                if low is None:
                    continue
                if not threading.main_thread().is_alive():   # the process is ending: it would only wait for these
                    return
                ident, out = self.idents[k]
                try:
                    compiled = low.compile(program_options("often") or None)
                except Exception:  # noqa: BLE001 - the quick compilation stays in use
                    return
                self.compiled[k] = compiled    # one list item: a call in another thread sees the old or the new
                self.lowered[k] = None
                _STAGES[ident] = (compiled, out, None)
                try:
                    _tier_marker(self.cache, ident[1]).touch()
                except OSError:
                    pass


def _compile_stage(pool, lowered, runs: str, cache: Path, ident: str):
    """(the Future of ``lowered``'s compilation, the lowering kept for the tier-up or None). With the tier-up on,
    every stage, a solver's loop too, is first compiled as a program run once (quickly: the first answer) and
    its lowering kept, for ``TIER_UP_CALLS``; a stage compiled again for running often before (``_tier_marker``)
    is compiled, or loaded, so at once. Without the tier-up each stage is compiled as ``runs`` says and no
    lowering is kept (a process holds one per structure otherwise)."""
    if _tier_marker(cache, ident).is_file():
        return pool.submit(lowered.compile, program_options("often") or None), None
    if not tier_up_enabled():
        return pool.submit(lowered.compile, program_options(runs) or None), None
    return pool.submit(lowered.compile, program_options("once") or None), lowered


def _staged_program(fn: Stages, key: str, tail: str, cache: Path, args):
    """A callable running ``fn``'s stages (``_StagedCall``), each kept from another program with that stage
    (``Stages.keys``), or loaded or traced (``_traced``) and compiled in a thread of its own while the next is
    traced; None where a stage cannot be exported."""
    from concurrent.futures import Future, ThreadPoolExecutor

    import jax

    spec, prior, futures, idents, lowerings = _spec(args), (), [], [], []
    with ThreadPoolExecutor(max_workers=len(fn.stages), thread_name_prefix="camfit-compile") as pool:
        for k, stage in enumerate(fn.stages):
            ident = (str(cache), _stage_ident(fn, k, key, tail, prior))
            kept = _STAGES.get(ident)
            if kept is None:
                exp = _traced(jax.jit(stage), ident[1], cache, (spec, prior))
                if exp is None:
                    return None
                lowered = jax.jit(exp.call).trace(spec, prior).lower()
                out = jax.tree_util.tree_unflatten(exp.out_tree, [jax.ShapeDtypeStruct(a.shape, a.dtype)
                                                                  for a in exp.out_avals])
                future, low = _compile_stage(pool, lowered, fn.runs[k], cache, ident[1])
                kept = (future, out, low)
            else:
                done = Future()
                done.set_result(kept[0])
                kept = (done, kept[1], kept[2])
            futures.append(kept[0])
            idents.append((ident, kept[1]))
            lowerings.append(kept[2])
            prior += (kept[1],)
        compiled = [f.result() for f in futures]   # a compilation's error is raised here
    if len(_STAGES) >= 256:
        _STAGES.clear()
    _STAGES.update((ident, (c, out, low)) for (ident, out), c, low in zip(idents, compiled, lowerings))
    order = sorted(range(len(fn.stages)), key=lambda k: fn.runs[k] != "often")
    return _StagedCall(compiled, lowerings, idents, cache, order)


@functools.lru_cache(maxsize=128)
def program_key(name: str, *static) -> str:
    """``call_traced_once``'s key of the program ``name`` for its static structure and options (their repr,
    computed once per combination)."""
    return repr((name,) + static)


def _dtype_of(a):
    """The dtype of an array, a tracer or a Python number."""
    import numpy as np

    return np.dtype(a.dtype) if hasattr(a, "dtype") else np.result_type(a)


def call_traced_once(fn, key: str, *args, options: dict | None = None):
    """``fn(*args)`` for a jitted ``fn`` (or ``Stages``), skipping JAX's tracing when the persistent cache is on.

    The first run traces ``fn`` as usual and stores the traced program (``jax.export``, StableHLO) beside
    the compiled ones, under ``key`` (which must name everything static about ``fn``) and the arguments'
    shapes and dtypes; later processes load it and call it, so that with a warm cache neither tracing nor
    compilation is repeated. ``Stages`` are stored and compiled stage by stage (see there). ``options``: the
    XLA options ``fn`` was jitted with, for the loaded program. Without the persistent cache this is
    ``fn(*args)``.
    """
    import jax

    cache = persistent_cache_dir()
    if cache is None:
        return fn(*args)
    # This process's own look-up first, by the key and the arguments' shapes and dtypes (no digest).
    fast = _fast_key(key, cache, args)
    call = _EXPORTS.get(fast)
    if call is None and fast in _PENDING:     # being prepared in a thread (``prepare_traced_once``): wait for it
        call = _PENDING.pop(fast).result()
        if call is not None:
            _EXPORTS[fast] = call
    if call is not None:
        return call(*args)
    with gc_paused():
        spec = _spec(args)
        tail = _ident_tail(spec, args)
        if isinstance(fn, Stages):
            call = _staged_program(fn, key, tail, cache, args) or fn
        else:
            exp = _traced(fn, key + tail, cache, spec)
            # not exportable: trace in every process
            call = fn if exp is None else jax.jit(exp.call, compiler_options=options or None)
        _EXPORTS[fast] = call
        return call(*args)


def program_made(key: str, *args) -> bool:
    """Whether ``call_traced_once(fn, key, *args)`` finds its program made in this process (it then only runs it,
    asynchronously: a caller may do host work while it runs)."""
    cache = persistent_cache_dir()
    return cache is not None and _fast_key(key, cache, args) in _EXPORTS


def _ident_tail(spec, args) -> str:
    """What a kept program's identity adds to its key: the arguments' spec and tree, the JAX and camfit versions."""
    import jax

    return f"|{spec}|{jax.tree_util.tree_structure(args)}|jax {jax.__version__}|{_camfit_version()}"


def _fast_key(key: str, cache: Path, args) -> tuple:
    """``call_traced_once``'s in-process look-up key of ``args`` (arrays or ``ShapeDtypeStruct``s)."""
    import jax
    import numpy as np

    return (key, str(cache), tuple(None if a is None else (np.shape(a), _dtype_of(a).str)
                                   for a in jax.tree_util.tree_leaves(args, is_leaf=lambda x: x is None)),
            jax.tree_util.tree_structure(args))


def prepare_traced_once(fn, key: str, *spec, options: dict | None = None):
    """Make, in the calling thread, the program ``call_traced_once(fn, key, *args)`` will run for arguments of
    ``spec`` (``jax.ShapeDtypeStruct``s): traced or loaded, and compiled, so that a later call (in any thread)
    only runs it, or waits for it while it is being made. Returns the spec of its output, or None without the
    persistent cache or where it cannot be exported (the call then traces as usual).

    Run in a worker thread before the inputs exist (XLA's compilation releases the GIL): a command that knows
    the shapes of a later step compiles it while an earlier one compiles."""
    from concurrent.futures import Future

    import jax

    cache = persistent_cache_dir()
    if cache is None:
        return None
    fast = _fast_key(key, cache, spec)
    if fast in _EXPORTS or fast in _PENDING:
        return None
    done = Future()
    _PENDING[fast] = done
    try:
        with gc_paused():
            tail = _ident_tail(_spec(spec), spec)
            exp = _traced(fn, key + tail, cache, spec)
            if exp is None:
                done.set_result(fn)
                return None
            done.set_result(jax.jit(exp.call, compiler_options=options or None).trace(*spec).lower().compile())
    except Exception:  # noqa: BLE001 - the call then traces and compiles it itself, raising what it raises
        done.set_result(None)
        return None
    return jax.tree_util.tree_unflatten(exp.out_tree, [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in exp.out_avals])


@functools.lru_cache(maxsize=1)
def _camfit_version() -> str:
    """The package version and a digest of camfit's own source: a traced program is stale as soon as any
    code it was traced from changes, released or not (a version number alone misses an edited checkout)."""
    import hashlib

    try:
        from importlib.metadata import version

        v = version("camfit")
    except Exception:  # noqa: BLE001
        v = "unknown"
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return f"{v}+{h.hexdigest()[:16]}"
