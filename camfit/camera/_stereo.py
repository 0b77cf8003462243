"""Left and right eyes around the cyclopean eye, separated by the IPD t (3.50)-(3.52).

Convention: T_left translates by (+t/2, 0, 0) *after* T_eye (3.50) — the model
moves right, which is the eye moving left to −t/2 on the cyclopean x̂ — and
T_right by (−t/2, 0, 0) (3.52). ``which`` is ``"left"``, ``"right"`` or
``"cyclopean"`` (no offset).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import as_float_array, check_finite, check_trailing, is_concrete
from ..geometry._rigid import translation_matrix

EYES = ("left", "right", "cyclopean")


def eye_sign(which: str) -> float:
    """+1 for the left eye's T_left, −1 for the right eye's T_right, 0 for the cyclopean eye."""
    if which not in EYES:
        raise ValueError(f"argument `which` must be one of {EYES}, got {which!r}.")
    return {"left": 1.0, "right": -1.0, "cyclopean": 0.0}[which]


def stereo_offset(ipd: Float[Array, "*batch"], which: str) -> Float[Array, "*batch 4 4"]:
    """T_left (3.50) or T_right (3.52) for interpupillary distance ``ipd`` (identity for the cyclopean eye)."""
    ipd = as_float_array("ipd", ipd)
    s = eye_sign(which)
    zeros = jnp.zeros_like(ipd)
    return translation_matrix(jnp.stack([s * ipd / 2, zeros, zeros], -1))


def stereo_eye_transform(T_cyc_world: Float[Array, "*batch 4 4"], ipd, which: str) -> Float[Array, "*batch 4 4"]:
    """T_left·T_eye or T_right·T_eye: world → the chosen eye's frame (3.51)."""
    T_cyc_world = check_trailing("T_cyc_world", T_cyc_world, (4, 4))
    return stereo_offset(ipd, which) @ T_cyc_world


def check_eye_inputs(T_eye_world, ipd, which: str):
    """The checks of ``eye_from_world``: ``T_eye_world`` (*batch, 4, 4) finite, ``ipd`` finite and ≥ 0 (and
    given for a left or right eye), ``which`` one of ``EYES``. Returns ``T_eye_world`` as an array (a float
    numpy array stays on the host)."""
    E = check_trailing("T_eye_world", T_eye_world, (4, 4), finite=True, host=True)
    eye_sign(which)
    if ipd is not None:
        check_finite("ipd", ipd)
        if is_concrete(ipd) and bool(np.any(np.asarray(ipd) < 0)):
            raise ValueError(f"argument `ipd` must not be negative, got {np.min(np.asarray(ipd))}.")
    elif which != "cyclopean":
        raise ValueError(f"argument `ipd` is required for which={which!r}.")
    return E


def eye_from_world(T_eye_world: Float[Array, "*batch 4 4"], ipd, which: str) -> Float[Array, "*batch 4 4"]:
    """World → eye of the ``which`` eye: T_left|right · T_eye (3.50, 3.52), or T_eye itself for the cyclopean eye."""
    E = jnp.asarray(check_eye_inputs(T_eye_world, ipd, which))
    if which != "cyclopean":
        E = stereo_offset(ipd, which).astype(E.dtype) @ E
    return E
