"""``camfit project SCENE.json``: project points through the whole chain and print JSON.

SCENE.json (see docs/formats.md):

    {"image_size": [W, H],
     "eye": {"position": [x, y, z],
             "look_at": {"target": [x, y, z], "up": [x, y, z]}   # or
             "quaternion_wxyz": [w, x, y, z]},                  # R_world_eye
     "frustum": {"l":…, "r":…, "b":…, "t":…, "n":…, "f":…},     # seed: f < n < 0
     "ipd": 0.064, "which": "left" | "right" | "cyclopean",
     "points": [[x, y, z], …]}
"""

from __future__ import annotations

import json
import math
import sys
import warnings

import numpy as np

from .. import _json_fields as J
from ..camera import eye_to_opencv, eye_transform, look_at, project
from ..geometry import quat_to_matrix
from .main import InputError


def register(sub) -> None:
    p = sub.add_parser(
        "project",
        help="project 3D points through the viewing chain (prints JSON)",
        description=__doc__.split("\n\n", 1)[0],
        epilog="example: camfit project scene.json > pixels.json   (format: docs/formats.md)",
    )
    p.add_argument("scene", help="SCENE.json")
    p.add_argument("--indent", type=int, default=None, help="indent the JSON output")
    p.add_argument("--lenient", action="store_true",
                   help="ignore unknown SCENE.json fields with a warning (default: exit 2 naming the field)")
    p.set_defaults(func=run)


SCENE_FIELDS = ("image_size", "eye", "frustum", "ipd", "which", "points")
EYE_FIELDS = ("position", "look_at", "quaternion_wxyz")


def parse_scene(doc: dict, strict: bool = True) -> dict:
    """The checked SCENE.json (module docstring); ``strict``: an unknown field is an error naming it and the
    nearest known one, else a ``UserWarning``."""
    unknown = J.check_keys(doc, SCENE_FIELDS, strict=strict)
    W, H = J.image_size(J.require(doc, "image_size", "image_size"))
    eye = J.require(doc, "eye", "eye")
    if not isinstance(eye, dict):
        raise InputError("field `eye` must be an object.")
    unknown += J.check_keys(eye, EYE_FIELDS, "eye", strict=strict)
    unknown += J.check_keys(eye.get("look_at"), ("target", "up"), "eye.look_at", strict=strict)
    unknown += J.check_keys(doc.get("frustum"), tuple("lrbtnf"), "frustum", strict=strict)
    for field in unknown:
        warnings.warn(f"SCENE field `{field}` is not a known field and is ignored.", UserWarning, stacklevel=2)
    position = np.array(J.vector(J.require(eye, "position", "eye.position"), 3, "eye.position"))
    has_look, has_quat = "look_at" in eye, "quaternion_wxyz" in eye
    if has_look == has_quat:
        raise InputError("field `eye` must hold exactly one of `look_at` and `quaternion_wxyz`.")
    if has_look:
        la = eye["look_at"]
        if not isinstance(la, dict):
            raise InputError("field `eye.look_at` must be an object with `target` and `up`.")
        target = np.array(J.vector(J.require(la, "target", "eye.look_at.target"), 3, "eye.look_at.target"))
        up = np.array(J.vector(J.require(la, "up", "eye.look_at.up"), 3, "eye.look_at.up"))
        if np.all(target == position):
            raise InputError("field `eye.look_at.target` equals `eye.position`: the look direction has zero length.")
        if np.all(up == 0):
            raise InputError("field `eye.look_at.up` is the zero vector.")
        orientation = {"target": target, "up": up}
    else:
        q = np.array(J.vector(eye["quaternion_wxyz"], 4, "eye.quaternion_wxyz"))
        if not np.any(q != 0):
            raise InputError("field `eye.quaternion_wxyz` is the zero quaternion, which is no rotation.")
        if abs(np.linalg.norm(q) - 1) > 1e-6:
            raise InputError(f"field `eye.quaternion_wxyz` must have unit norm, got norm {np.linalg.norm(q):.9g}.")
        orientation = {"quaternion": q}
    frustum = J.frustum(J.require(doc, "frustum", "frustum"))
    which = J.choice(doc.get("which", "cyclopean"), ("left", "right", "cyclopean"), "which")
    ipd = None
    if "ipd" in doc:
        ipd = J.number(doc["ipd"], "ipd")
        if ipd < 0:
            raise InputError(f"field `ipd` must not be negative, got {ipd}.")
    if which != "cyclopean" and ipd is None:
        raise InputError(f"field `ipd` is required when `which` is {which!r}.")
    points = np.array(J.vectors(J.require(doc, "points", "points"), 3, "points"))
    return dict(image_size=(W, H), position=position, frustum=frustum, which=which, ipd=ipd,
                points=points, **orientation)


def eye_transform_of(scene: dict):
    if "quaternion" in scene:
        return eye_transform(scene["position"], quat_to_matrix(scene["quaternion"]))
    return look_at(scene["position"], scene["target"], scene["up"])


def _clean(a) -> list:
    """Nested lists with NaN as null."""
    return [[None if not math.isfinite(v) else v for v in row] for row in np.asarray(a, dtype=float).tolist()]


def project_scene(scene: dict) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    T = eye_transform_of(scene)
    pr = project(np.asarray(scene["points"], dtype=np.float64), T, np.asarray(scene["frustum"]),
                 scene["image_size"], ipd=scene["ipd"], which=scene["which"])
    cam = eye_to_opencv(T, np.asarray(scene["frustum"]), scene["image_size"], ipd=scene["ipd"],
                        which=scene["which"])
    ndc = np.asarray(pr.ndc)
    return {
        "image_size": list(scene["image_size"]),
        "which": scene["which"],
        "pixel_convention": "opencv: origin at the centre of the top-left pixel, v down",
        "pixels": _clean(pr.pixels),
        "pixels_seed": _clean(pr.pixels_seed),
        "ndc_z": [None if not math.isfinite(v) else v for v in ndc[:, 2].tolist()],
        "depth": np.asarray(pr.depth).tolist(),
        "in_front": np.asarray(pr.in_front).tolist(),
        "in_frustum": np.asarray(pr.in_frustum).tolist(),
        "opencv": {"K": np.asarray(cam.K).tolist(), "rvec": np.asarray(cam.rvec).tolist(),
                   "tvec": np.asarray(cam.tvec).tolist()},
    }


def run(args) -> int:
    with warnings.catch_warnings(record=True) as ignored:
        warnings.simplefilter("always", UserWarning)
        scene = parse_scene(J.load_json(args.scene, "SCENE"), strict=not args.lenient)
    for w in ignored:
        print(f"warning: {w.message}", file=sys.stderr)
    json.dump(project_scene(scene), sys.stdout, indent=args.indent)
    sys.stdout.write("\n")
    return 0
