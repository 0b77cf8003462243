"""Reading and checking the fields of JSON documents (SCENE.json, PROBLEM.json, RESULT.json, …).

Every failure raises ``ValueError`` with one sentence that names the field
(``eye.position``, ``points[3]``, …); the command line turns it into exit code 2.
"""

from __future__ import annotations

import difflib
import json
import math
from pathlib import Path


def check_keys(doc: dict, allowed, where: str = "", strict: bool = True) -> list[str]:
    """The fields of the object ``doc`` (at ``where``, "" for the top level) whose keys are not in ``allowed``.

    ``strict``: the first raises ``ValueError`` naming it, with the nearest allowed key as a hint (a typo such
    as ``model.stero`` must not be ignored silently). ``strict=False`` returns them, for the caller to warn.
    """
    if not isinstance(doc, dict):
        return []
    allowed = tuple(allowed)
    prefix = f"{where}." if where else ""
    unknown = [k for k in doc if isinstance(k, str) and k not in allowed]
    if unknown and strict:
        k = unknown[0]
        near = difflib.get_close_matches(k, allowed, n=1)
        hint = f"did you mean `{prefix}{near[0]}`?" if near else f"the fields are {', '.join(allowed)}"
        raise ValueError(f"field `{prefix}{k}` is not a known field ({hint}).")
    return [prefix + k for k in unknown]



def load_json(path: str, what: str) -> dict:
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} file {path!r} is a directory, not a JSON file.")
    if not p.is_file():
        raise ValueError(f"{what} file {path!r} does not exist.")
    try:
        doc = json.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{what} file {path!r} is not UTF-8 text (a binary file?), so not JSON.") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{what} file {path!r} is not valid JSON ({err.msg} at line {err.lineno}).") from err
    except OSError as err:
        raise ValueError(f"{what} file {path!r} cannot be read ({err.strerror}).") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{what} file {path!r} must hold a JSON object at the top level.")
    return doc


def require(doc: dict, key: str, field: str):
    if not isinstance(doc, dict) or key not in doc:
        raise ValueError(f"field `{field}` is missing.")
    return doc[key]


def number(x, field: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"field `{field}` must be a number, got {json.dumps(x)}.")
    if not math.isfinite(float(x)):
        raise ValueError(f"field `{field}` must be finite, got {x}.")
    return float(x)


def vector(x, n: int, field: str) -> list[float]:
    if not isinstance(x, list) or len(x) != n:
        got = f"{len(x)} values" if isinstance(x, list) else json.dumps(x)
        raise ValueError(f"field `{field}` must be a list of {n} numbers, got {got}.")
    return [number(v, f"{field}[{i}]") for i, v in enumerate(x)]


def vectors(x, n: int, field: str, min_count: int = 1) -> list[list[float]]:
    if not isinstance(x, list) or len(x) < min_count:
        raise ValueError(f"field `{field}` must be a list of at least {min_count} points of {n} numbers.")
    return [vector(v, n, f"{field}[{i}]") for i, v in enumerate(x)]


def image_size(x, field: str = "image_size") -> tuple[int, int]:
    v = vector(x, 2, field)
    if any(c != int(c) or c <= 0 for c in v):
        raise ValueError(f"field `{field}` must be two positive integers [W, H], got {x}.")
    return int(v[0]), int(v[1])


def frustum(x, field: str = "frustum") -> list[float]:
    if not isinstance(x, dict):
        raise ValueError(f"field `{field}` must be an object with keys l, r, b, t, n, f.")
    l, r, b, t, n, f = (number(require(x, k, f"{field}.{k}"), f"{field}.{k}") for k in "lrbtnf")
    if n >= 0:
        raise ValueError(f"field `{field}.n` must be negative (the eye looks down −z), got {n}.")
    if f >= n:
        raise ValueError(f"field `{field}.f` must be less than `{field}.n` (f < n < 0), got f = {f}, n = {n}.")
    if l >= r:
        raise ValueError(f"field `{field}.l` must be less than `{field}.r`, got l = {l}, r = {r}.")
    if b >= t:
        raise ValueError(f"field `{field}.b` must be less than `{field}.t`, got b = {b}, t = {t}.")
    return [l, r, b, t, n, f]


def choice(x, options: tuple[str, ...], field: str) -> str:
    if x not in options:
        raise ValueError(f"field `{field}` must be one of {', '.join(map(repr, options))}, got {json.dumps(x)}.")
    return x
