"""Stored corners with ids (docs/formats.md, "Stored corners with ids"): any number of cameras, each view a
subset of the board's corners named by id; the reader, the writer, and the dense padded arrays an N-camera fit
takes (``dense_id_corners``).

JSON: ``{"image_size": {cam: [W, H]}, "object_points": {id: [x, y, z]}, "cameras": {cam: {view: {"ids": [...],
"pixels": [[u, v], ...]}}}}`` with an optional ``"target"`` (the board spec that made it); pixels are OpenCV's
(origin at the centre of the top-left pixel).
"""

from __future__ import annotations

import json
import os
import warnings
from typing import NamedTuple

import numpy as np
from jaxtyping import Bool, Float, Int

from .. import _json_fields as J
from ._targets import check_view_ids
from ._views import natural_sorted

ID_CORNERS_FIELDS = ("image_size", "object_points", "cameras", "target")
VIEW_FIELDS = ("ids", "pixels")


class ViewCorners(NamedTuple):
    """One camera's corners in one view: ``ids`` (n,) int64 and ``pixels`` (n, 2) float64, row k at id k."""

    ids: np.ndarray
    pixels: np.ndarray


class IdCorners(NamedTuple):
    """Corners with ids of a rig: ``image_size`` {camera: (W, H)}, ``object_points`` {id: (3,) float64},
    ``cameras`` {camera: {view: ViewCorners}} (a camera may have no views), ``target`` the board spec or None."""

    image_size: dict
    object_points: dict
    cameras: dict
    target: str | None = None


class DenseIdCorners(NamedTuple):
    """``IdCorners`` as padded arrays: ``cameras`` (C names), ``views`` (V names, natural order), ``ids`` (N,)
    the union of the ids seen, ``object_points`` (N, 3), ``pixels`` (C, V, N, 2) with 0 where not seen,
    ``mask`` (C, V, N) True where that camera saw that corner in that view, ``image_size`` (C, 2)."""

    cameras: list
    views: list
    ids: Int[np.ndarray, " N"]
    object_points: Float[np.ndarray, "N 3"]
    pixels: Float[np.ndarray, "C V N 2"]
    mask: Bool[np.ndarray, "C V N"]
    image_size: Int[np.ndarray, "C 2"]


def check_id_corners(corners: IdCorners, where: str = "argument `corners`") -> IdCorners:
    """``corners`` with every array as its type says, checked: each camera has an image size, each view's ids are
    object points and none is repeated; a ValueError naming the camera, the view and the id."""
    obj = {int(i): np.asarray(p, np.float64).reshape(3) for i, p in corners.object_points.items()}
    bad = [i for i, p in obj.items() if not np.all(np.isfinite(p))]
    if bad:
        raise ValueError(f"{where}: the object point of id {bad[0]} is not finite.")
    board = np.array(sorted(obj), np.int64)
    sizes = {str(c): tuple(int(v) for v in s) for c, s in corners.image_size.items()}
    cams = {}
    for cam, views in corners.cameras.items():
        cam = str(cam)
        if cam not in sizes:
            raise ValueError(f"{where}: camera {cam!r} has no image size.")
        cams[cam] = {}
        for view, vc in views.items():
            ids, pix = vc.ids, vc.pixels
            cams[cam][str(view)] = ViewCorners(*check_view_ids(ids, pix, board, f"camera {cam!r}, view {view!r}"))
    return IdCorners(sizes, obj, cams, corners.target)


def read_id_corners(path: str, strict: bool = True) -> IdCorners:
    """The corners with ids of a JSON file; a ValueError naming the file and the field (``strict``: an unknown
    field too, as PROBLEM.json's; ``strict=False`` warns and ignores it)."""
    doc = J.load_json(path, "corners")
    try:
        return _from_doc(doc, strict)
    except ValueError as err:
        raise ValueError(f"corners file {path!r}: {err}") from None


def _object(x, field: str) -> dict:
    if not isinstance(x, dict):
        raise ValueError(f"field `{field}` must be an object.")
    return x


def _from_doc(doc: dict, strict: bool) -> IdCorners:
    def keys(d, allowed, where):
        for f in J.check_keys(d, allowed, where, strict=strict):
            warnings.warn(f"corners field `{f}` is not a known field and is ignored.", UserWarning, stacklevel=4)

    keys(doc, ID_CORNERS_FIELDS, "")
    sizes = {c: J.image_size(s, f"image_size.{c}")
             for c, s in _object(J.require(doc, "image_size", "image_size"), "image_size").items()}
    obj = {}
    for i, p in _object(J.require(doc, "object_points", "object_points"), "object_points").items():
        if not (i.lstrip("-").isdigit()):
            raise ValueError(f"field `object_points.{i}`: the key must be a whole-number id.")
        obj[int(i)] = np.array(J.vector(p, 3, f"object_points.{i}"))
    cams = {}
    for cam, views in _object(J.require(doc, "cameras", "cameras"), "cameras").items():
        cams[cam] = {}
        for view, v in _object(views, f"cameras.{cam}").items():
            where = f"cameras.{cam}.{view}"
            keys(_object(v, where), VIEW_FIELDS, where)
            ids = J.require(v, "ids", f"{where}.ids")
            if not isinstance(ids, list) or not all(isinstance(k, int) and not isinstance(k, bool) for k in ids):
                raise ValueError(f"field `{where}.ids` must be a list of whole numbers.")
            pix = J.vectors(J.require(v, "pixels", f"{where}.pixels"), 2, f"{where}.pixels", min_count=0)
            cams[cam][view] = ViewCorners(np.array(ids, np.int64), np.array(pix, np.float64).reshape(-1, 2))
    target = doc.get("target")
    if target is not None and not isinstance(target, str):
        raise ValueError("field `target` must be a board spec string.")
    return check_id_corners(IdCorners(sizes, obj, cams, target), "corners")


def id_corners_dict(corners: IdCorners) -> dict:
    """The JSON object of ``corners`` (checked first, ``check_id_corners``)."""
    c = check_id_corners(corners)
    doc = {"image_size": {cam: list(s) for cam, s in c.image_size.items()},
           "object_points": {str(i): [float(v) for v in c.object_points[i]] for i in sorted(c.object_points)},
           "cameras": {cam: {view: {"ids": vc.ids.tolist(), "pixels": vc.pixels.tolist()}
                             for view, vc in views.items()} for cam, views in c.cameras.items()}}
    if c.target is not None:
        doc["target"] = c.target
    return doc


def write_id_corners(path: str, corners: IdCorners) -> None:
    """Writes ``corners`` as the JSON of ``read_id_corners`` (floats as Python's repr, so it reads back exactly)."""
    doc = id_corners_dict(corners)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(doc, f)
        f.write("\n")


def dense_id_corners(corners: IdCorners, cameras=None) -> DenseIdCorners:
    """``corners`` as padded arrays (``DenseIdCorners``) over ``cameras`` (default: all, in the file's order) and
    the union of their views and ids."""
    c = check_id_corners(corners)
    cams = list(c.cameras) if cameras is None else [str(x) for x in cameras]
    missing = [x for x in cams if x not in c.cameras and x not in c.image_size]
    if missing:
        raise ValueError(f"argument `cameras`: camera {missing[0]!r} is not in the corners.")
    views = natural_sorted({v for x in cams for v in c.cameras.get(x, {})})
    ids = np.unique(np.concatenate([vc.ids for x in cams for vc in c.cameras.get(x, {}).values()] +
                                   [np.zeros(0, np.int64)]))
    col = {int(i): k for k, i in enumerate(ids)}
    row = {v: k for k, v in enumerate(views)}
    pixels = np.zeros((len(cams), len(views), len(ids), 2))
    mask = np.zeros((len(cams), len(views), len(ids)), bool)
    for a, x in enumerate(cams):
        for v, vc in c.cameras.get(x, {}).items():
            k = [col[int(i)] for i in vc.ids]
            pixels[a, row[v], k] = vc.pixels
            mask[a, row[v], k] = True
    obj = np.array([c.object_points[int(i)] for i in ids], np.float64).reshape(-1, 3)
    size = np.array([c.image_size[x] for x in cams], np.int64).reshape(-1, 2)
    return DenseIdCorners(cams, views, ids, obj, pixels, mask, size)


def id_corners_from_detections(target, detections: dict, view_name=None) -> IdCorners:
    """The corners with ids of ``detections`` {camera: ``TargetDetection``} of ``target``; ``view_name(path)``
    names each image's view (default: the file's stem), so that views seen by several cameras share a name."""
    name = view_name or (lambda p: os.path.splitext(os.path.basename(p))[0])
    sizes, cams = {}, {}
    for cam, det in detections.items():
        if det.image_size is None:
            raise ValueError(f"argument `detections`: camera {cam!r} has no readable image.")
        sizes[str(cam)] = tuple(det.image_size)
        cams[str(cam)] = {}
        for p, v in det.views.items():
            view = str(name(p))
            if view in cams[str(cam)]:
                raise ValueError(f"argument `detections`: camera {cam!r} has two images of view {view!r}.")
            cams[str(cam)][view] = ViewCorners(np.array(v["ids"], np.int64), np.array(v["pixels"]).reshape(-1, 2))
    obj = {int(i): p for i, p in zip(target.ids, target.object_points)}
    return check_id_corners(IdCorners(sizes, obj, cams, target.spec))
