"""The input of a display calibration: sessions of alignments read into units (one eye name in one wearing),
their checks, and the padded arrays the vmapped fits take."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from .._checks import is_concrete
from .._compile_cache import bucket_size
from ..camera._pixels import flip_pixels, outside_image
from ._formats import EYE_NAMES


@dataclasses.dataclass
class Unit:
    """One eye name in one wearing: its alignments (OpenCV pixels)."""

    session: int
    eye: str
    X: np.ndarray        # (N, 3)
    uv: np.ndarray       # (N, 2), OpenCV pixels

    @property
    def name(self) -> str:
        return f"sessions[{self.session}]['{self.eye}']"


def read_sessions(sessions, H: int, convention: str) -> list[Unit]:
    if isinstance(sessions, Mapping) or not isinstance(sessions, (list, tuple)) or not sessions:
        raise ValueError("argument `sessions` must be a non-empty list of sessions (dicts from eye name to "
                         "{'points', 'pixels'}).")
    units = []
    for i, s in enumerate(sessions):
        if not isinstance(s, Mapping) or not s:
            raise ValueError(f"argument `sessions[{i}]` must be a non-empty dict from eye name to alignments.")
        for eye, a in s.items():
            if eye not in EYE_NAMES:
                raise ValueError(f"argument `sessions[{i}]` names an unknown eye {eye!r} (use one of "
                                 f"{', '.join(EYE_NAMES)}).")
            name = f"sessions[{i}]['{eye}']"
            if not isinstance(a, Mapping) or "points" not in a or "pixels" not in a:
                raise ValueError(f"argument `{name}` must be a dict with 'points' (N, 3) and 'pixels' (N, 2).")
            arrs = []
            for key, k in (("points", 3), ("pixels", 2)):
                v = a[key]
                if not is_concrete(v):
                    raise ValueError(f"argument `{name}['{key}']` must be concrete values, not traced.")
                try:
                    v = np.asarray(v, dtype=np.float64)
                except (TypeError, ValueError) as err:
                    raise ValueError(f"argument `{name}['{key}']` must be an array of numbers.") from err
                if v.ndim != 2 or v.shape[1] != k:
                    raise ValueError(f"argument `{name}['{key}']` must have shape (N, {k}), got {v.shape}.")
                if not np.all(np.isfinite(v)):
                    raise ValueError(f"argument `{name}['{key}']` holds NaN or infinite values.")
                arrs.append(v)
            X, px = arrs
            if len(X) != len(px):
                raise ValueError(f"argument `{name}` has {len(X)} points but {len(px)} pixels.")
            uv = px if convention == "opencv" else flip_pixels(px, H)   # "lavalle": bottom-left origin
            units.append(Unit(i, eye, X, np.asarray(uv, dtype=np.float64)))
    return units


DUPLICATE_PX = 1.0        # px RMS: two wearings' alignments closer than this in the display …
DUPLICATE_M = 1e-3        # … and than this (m RMS) in the tracker are one wearing given twice (a head moves by
                          # centimetres between wearings, and a wearer's own crosshair clicks scatter by pixels)


def check_inside(units: list[Unit], size) -> None:
    """Refuse an alignment pixel outside the display (a crosshair is drawn on it; ``outside_image``)."""
    W, H = size
    for u in units:
        out = outside_image(u.uv, size)
        if np.any(out):
            k = int(np.argmax(out))
            raise ValueError(f"argument `{u.name}['pixels'][{k}]` lies outside the {W}×{H} display of `image_size` "
                             f"({int(out.sum())} of its {len(out)} pixels do): are the pixels from another display "
                             "size?")


def check_duplicates(units: list[Unit], n_sessions: int) -> None:
    """Refuse sessions that repeat an earlier one: every eye's alignments equal within ``DUPLICATE_PX`` and
    ``DUPLICATE_M`` (a wearing copied counts as several, and the statistics of the wearings would be false)."""
    by_session = [{u.eye: u for u in units if u.session == i} for i in range(n_sessions)]
    repeats = {}
    for j in range(n_sessions):
        for i in range(j):
            a, b = by_session[i], by_session[j]
            if i in repeats or set(a) != set(b) or any(len(a[e].X) != len(b[e].X) for e in a):
                continue
            if all(np.sqrt(np.mean(np.sum((a[e].uv - b[e].uv) ** 2, -1))) <= DUPLICATE_PX and
                   np.sqrt(np.mean(np.sum((a[e].X - b[e].X) ** 2, -1))) <= DUPLICATE_M for e in a):
                repeats[j] = i
                break
    if repeats:
        pairs = ", ".join(f"sessions[{j}] repeats sessions[{i}]" for j, i in repeats.items())
        raise ValueError(f"argument `sessions` holds duplicate sessions ({pairs}: the same alignments within "
                         f"{DUPLICATE_PX:g} px and {DUPLICATE_M * 1000:g} mm); give each wearing once.")


def check_count(u: Unit, need: int, model: str, why: str) -> None:
    if len(u.X) < need:
        raise ValueError(f"argument `{u.name}` has {len(u.X)} alignments; model {model!r} needs at least {need} "
                         f"({why}).")


def check_spread(u: Unit) -> None:
    """The DLT needs points off one line (one ray) and off one plane."""
    c = u.X - u.X.mean(0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] == 0 or s[1] <= 1e-6 * s[0]:
        raise ValueError(f"argument `{u.name}`: all points lie on one ray (one line), which cannot fix a projection; "
                         "align points in other directions.")
    if s[2] <= 1e-6 * s[0]:
        raise ValueError(f"argument `{u.name}`: all points lie in one plane, which cannot fix a 3×4 projection; "
                         "align points at several depths.")


def bucket(n: int, least: int = 16) -> int:
    return bucket_size(n, least)


def pad_units(units: list[Unit], n_units: int | None = None):
    """(X (U, N, 3), uv (U, N, 2), w (U, N)) with N a power of two; padded rows repeat a point, weight 0."""
    N = bucket(max(len(u.X) for u in units))
    U = n_units or len(units)
    X = np.zeros((U, N, 3))
    uv = np.zeros((U, N, 2))
    w = np.zeros((U, N))
    for k in range(U):
        u = units[k % len(units)]
        n = len(u.X)
        X[k], uv[k] = u.X[np.arange(N) % n], u.uv[np.arange(N) % n]
        w[k, :n] = 1.0
    return X, uv, w


def mirror_error(u: Unit, convention: str) -> ValueError:
    return ValueError(f"argument `pixel_convention` ({convention!r}): the data fit a mirror image: is "
                      f"`pixel_convention` right? ({u.name}: the points lie behind the eye of every proper camera "
                      "that fits them)")
