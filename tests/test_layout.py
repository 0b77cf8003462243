"""The layout's promises (docs/architecture.md): imports run one way, none hides inside a function, and the
repository reads nothing outside itself."""

import ast
import importlib
import pathlib
import subprocess
import types

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / "camfit"
# numerics, geometry ← camera ← fit / mesh ← calib / display ← bench ← cli; the top-level helpers sit below all of them.
LEVEL = {"_checks": 0, "_json_fields": 0, "_compile_cache": 0, "_sharding": 0, "_deprecated": 0, "numerics": 1,
         "geometry": 1,
         "camera": 2,
         "fit": 3, "mesh": 3, "calib": 4, "display": 4, "bench": 5, "cli": 6, "data": 0}


def _room(path: pathlib.Path) -> str:
    rel = path.relative_to(PKG).parts
    return rel[0].removesuffix(".py") if len(rel) > 1 or rel[0] != "__init__.py" else "__init__"


# Scripts run in a child process of their own (``python camfit/bench/_tour.py``), users of camfit as a user's
# script is: their ``import camfit`` is what they time.
SCRIPTS = {"bench/_tour.py"}


def _targets(path, node):
    """The camfit modules an import statement names, as paths under camfit ([] for the package itself)."""
    if isinstance(node, ast.ImportFrom) and node.level > 0:
        base = list(path.relative_to(PKG).parts[:-1])
        base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
        if node.module is None:      # from .. import _json_fields
            return [base + [a.name] for a in node.names]
        return [base + node.module.split(".")]
    if isinstance(node, ast.ImportFrom) and node.module.split(".")[0] == "camfit":   # from camfit.x import y
        rest = node.module.split(".")[1:]
        return [rest + [a.name] for a in node.names] if not rest else [rest]
    if isinstance(node, ast.Import):                                               # import camfit[.x]
        return [a.name.split(".")[1:] for a in node.names if a.name.split(".")[0] == "camfit"]
    return []


def _imports(path):
    """(target subpackage or "camfit" for the package itself, inside a function?, line) of each camfit import."""
    tree = ast.parse(path.read_text())
    parents = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parents[child] = node
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        for target in _targets(path, node):
            in_function = False
            p = parents.get(node)
            while p is not None:
                if isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    in_function = True
                p = parents.get(p)
            yield (target[0].removesuffix(".py") if target else "camfit"), in_function, node.lineno


MODULES = sorted(p for p in PKG.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_run_one_way_and_at_the_top(path):
    room = _room(path)
    if room == "__init__" or str(path.relative_to(PKG)) in SCRIPTS:
        return
    for target, in_function, line in _imports(path):
        where = f"{path.relative_to(ROOT)}:{line}"
        assert target != "camfit", f"{where} imports the package camfit itself (import what it needs from its room)"
        assert not in_function, f"{where} imports camfit.{target} inside a function"
        assert LEVEL[target] <= LEVEL[room], f"{path.relative_to(ROOT)}:{line}: {room} imports {target}, above it"
        if LEVEL[target] == LEVEL[room] and target != room:
            raise AssertionError(f"{path.relative_to(ROOT)}:{line}: {room} imports its sibling {target}")


def test_nothing_in_the_repository_reads_outside_it():
    outside = "../" + "shared"   # spelled in two parts so that this file does not find itself
    hits = subprocess.run(["git", "grep", "-nIF", outside, "--", "."], cwd=ROOT, capture_output=True,
                          text=True).stdout
    assert hits == "", hits


SUBPACKAGES = ("geometry", "camera", "mesh", "fit", "calib", "display", "bench")


def test_the_top_level_offers_a_short_list_each_from_its_subpackage():
    import warnings

    import camfit

    assert len(camfit.__all__) <= 60, len(camfit.__all__)
    assert len(set(camfit.__all__)) == len(camfit.__all__)
    subs = {s: importlib.import_module(f"camfit.{s}") for s in SUBPACKAGES}
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)   # an ``__all__`` name is never a deprecated one
        for n in camfit.__all__:
            obj = getattr(camfit, n)
            if isinstance(obj, types.ModuleType):
                assert obj is subs.get(n, obj) and obj.__name__ == f"camfit.{n}", n
                continue
            homes = [s for s, m in subs.items() if n in m.__all__ and getattr(m, n) is obj]
            if getattr(obj, "__module__", "") == "camfit._sharding":   # devices (docs/scaling.md): below every subpackage
                continue
            assert homes, f"camfit.{n} is in no subpackage's __all__ (or is another object there)"


@pytest.mark.parametrize("sub", SUBPACKAGES)
def test_every_subpackage_lists_its_public_names_and_no_helper(sub):
    import warnings

    mod = importlib.import_module(f"camfit.{sub}")
    assert mod.__all__, sub
    helpers = {"view_key", "natural_sorted", "OPENCV_FLIP", "check_K", "check_image_size", "find_images"}
    assert not helpers & set(mod.__all__), (sub, sorted(helpers & set(mod.__all__)))
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for n in mod.__all__:
            assert not n.startswith("_")
            assert getattr(mod, n) is not None, (sub, n)
