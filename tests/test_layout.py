"""The layout's promises (docs/architecture.md): imports run one way, none hides inside a function, and the
repository reads nothing outside itself."""

import ast
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / "camfit"
# numerics, geometry ← camera ← fit / mesh ← calib / display ← bench ← cli; the top-level helpers sit below all of them.
LEVEL = {"_checks": 0, "_json_fields": 0, "_compile_cache": 0, "_sharding": 0, "numerics": 1, "geometry": 1,
         "camera": 2,
         "fit": 3, "mesh": 3, "calib": 4, "display": 4, "bench": 5, "cli": 6, "data": 0}


def _room(path: pathlib.Path) -> str:
    rel = path.relative_to(PKG).parts
    return rel[0].removesuffix(".py") if len(rel) > 1 or rel[0] != "__init__.py" else "__init__"


def _imports(path):
    tree = ast.parse(path.read_text())
    parents = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parents[child] = node
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            base = list(path.relative_to(PKG).parts[:-1])
            base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
            if node.module is None:      # from .. import _json_fields
                target = base + [node.names[0].name]
            else:
                target = base + node.module.split(".")
            in_function = False
            p = parents.get(node)
            while p is not None:
                if isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    in_function = True
                p = parents.get(p)
            yield target[0].removesuffix(".py"), in_function, node.lineno


MODULES = sorted(p for p in PKG.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_run_one_way_and_at_the_top(path):
    room = _room(path)
    if room == "__init__":
        return
    for target, in_function, line in _imports(path):
        assert not in_function, f"{path.relative_to(ROOT)}:{line} imports camfit.{target} inside a function"
        assert LEVEL[target] <= LEVEL[room], f"{path.relative_to(ROOT)}:{line}: {room} imports {target}, above it"
        if LEVEL[target] == LEVEL[room] and target != room:
            raise AssertionError(f"{path.relative_to(ROOT)}:{line}: {room} imports its sibling {target}")


def test_nothing_in_the_repository_reads_outside_it():
    outside = "../" + "shared"   # spelled in two parts so that this file does not find itself
    hits = subprocess.run(["git", "grep", "-nIF", outside, "--", "."], cwd=ROOT, capture_output=True,
                          text=True).stdout
    assert hits == "", hits


def test_every_subpackage_reexports_what_camfit_exports():
    import camfit

    for sub in ("geometry", "camera", "mesh", "fit", "calib", "display", "bench"):
        mod = getattr(camfit, sub, None) or __import__(f"camfit.{sub}", fromlist=["_"])
        names = [n for n in vars(mod) if not n.startswith("_")]
        assert names, sub
        for n in names:
            obj = getattr(mod, n)
            if n == sub:   # camfit.fit is the subpackage itself (callable: it calls camfit.fit.fit)
                assert callable(getattr(camfit, sub))
                continue
            if hasattr(camfit, n) and not isinstance(obj, type(camfit)):
                assert getattr(camfit, n) is obj, (sub, n)
