"""The one home of the two flips between camfit's conventions and OpenCV's.

- The axis flip F = diag(1, −1, −1): camfit's eye looks down −z with y up
  (Fig. 3.14), OpenCV's camera looks down +z with y down. For an eye-space
  transform E (world → eye), OpenCV's camera is R_cv = F·E[:3,:3],
  t_cv = F·E[:3,3], and a point in the eye frame is F·p in OpenCV's.
- The pixel flip v = (H − 1) − y: the seed's pixel (0, 0) is the bottom-left
  pixel (3.49), OpenCV's is the centre of the top-left one with v down. The
  map is its own inverse.

Every other module calls these; none writes the flips again.
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_trailing

OPENCV_FLIP = np.diag([1.0, -1.0, -1.0])   # F: camfit eye axes → OpenCV camera axes (and back)


def check_image_size(image_size) -> tuple[int, int]:
    """Check that ``image_size`` is (W, H), two positive integers; return them as ints."""
    try:
        arr = np.asarray(image_size)
        W, H = (int(v) for v in arr.reshape(-1))
    except (TypeError, ValueError) as err:
        raise ValueError(f"argument `image_size` must be two integers (W, H), got {image_size!r}.") from err
    if arr.size != 2 or not np.allclose(np.asarray(image_size, dtype=float), [W, H]):
        raise ValueError(f"argument `image_size` must be two integers (W, H), got {image_size!r}.")
    if W <= 0 or H <= 0:
        raise ValueError(f"argument `image_size` must be positive, got {(W, H)}.")
    return W, H


PIXEL_CONVENTIONS = ("opencv", "lavalle")   # top-left origin, v down; the book's bottom-left origin (3.49), y up


def check_pixel_convention(value, name: str = "pixel_convention") -> str:
    """``value`` as one of PIXEL_CONVENTIONS: "opencv" or "lavalle"; "seed" is the deprecated name of "lavalle"."""
    if isinstance(value, str) and value == "seed":
        warnings.warn("pixel_convention='seed' is deprecated; use 'lavalle'", DeprecationWarning, stacklevel=3)
        return "lavalle"
    if not isinstance(value, str) or value not in PIXEL_CONVENTIONS:
        raise ValueError(f"argument `{name}` must be 'opencv' or 'lavalle', got {value!r}.")
    return value


def outside_image(px, image_size):
    """(…, N) whether each pixel of ``px`` (…, N, 2) lies outside the image: OpenCV's pixel centres are at
    0 … W − 1, so the image spans [−0.5, W − 0.5] × [−0.5, H − 0.5] (the same in the book's bottom-left
    convention). NaN (an unseen corner) is inside. numpy in, numpy out."""
    W, H = (float(s) for s in image_size)
    u, v = px[..., 0], px[..., 1]
    with np.errstate(invalid="ignore"):
        return (u < -0.5) | (u > W - 0.5) | (v < -0.5) | (v > H - 0.5)


def flip_rows(y, height):
    """The pixel flip v = (H − 1) − y (seed rows ↔ OpenCV rows); numpy in, numpy out; jnp in, jnp out."""
    return (height - 1) - y


def flip_pixels(pixels, height):
    """(x, y) → (x, (H − 1) − y) on the last axis of a numpy or jax array (either direction)."""
    mod = jnp if not isinstance(pixels, np.ndarray) else np
    return mod.stack([pixels[..., 0], flip_rows(pixels[..., 1], height)], -1)


def seed_to_opencv_pixels(pixels_seed: Float[Array, "*batch 2"], image_size) -> Float[Array, "*batch 2"]:
    """(x_pix, y_pix) of (3.49) → OpenCV (u, v) = (x_pix, (H−1) − y_pix)."""
    _, H = check_image_size(image_size)
    return flip_pixels(check_trailing("pixels_seed", pixels_seed, (2,)), H)


def opencv_to_seed_pixels(pixels: Float[Array, "*batch 2"], image_size) -> Float[Array, "*batch 2"]:
    """OpenCV (u, v) → the seed's (x_pix, y_pix) = (u, (H−1) − v); the map is its own inverse."""
    _, H = check_image_size(image_size)
    return flip_pixels(check_trailing("pixels", pixels, (2,)), H)


def flip_axes(x):
    """Multiply the last axis (length 3) by F = diag(1, −1, −1): eye points ↔ OpenCV camera points."""
    mod = np if isinstance(x, np.ndarray) else jnp
    return x * mod.asarray([1.0, -1.0, -1.0], dtype=x.dtype)


def eye_to_opencv_frame(E_eye_world):
    """(R_cv, t_cv) of OpenCV's camera for a stack of world → eye transforms (…, 4, 4) or (…, 3, 4)."""
    mod = np if isinstance(E_eye_world, np.ndarray) else jnp
    F = mod.asarray(OPENCV_FLIP, dtype=E_eye_world.dtype)
    return F @ E_eye_world[..., :3, :3], flip_axes(E_eye_world[..., :3, 3])


def opencv_quat_of_eye(q_world_eye):
    """The quaternion (w, x, y, z) of OpenCV's R_cv = F·R_eye_world from the eye's R_world_eye quaternion (…, 4).

    F is the half-turn about x, q_F = (0, 1, 0, 0), and R_eye_world is the conjugate's rotation: q_F ⊗ q̄ =
    (x, w, z, −y) for q = (w, x, y, z), a permutation with one sign, exact (no Shepperd on F·R)."""
    q = check_trailing("q_world_eye", q_world_eye, (4,))
    return jnp.stack([q[..., 1], q[..., 0], q[..., 3], -q[..., 2]], -1)


def eye_quat_of_opencv(q_cv):
    """The inverse of ``opencv_quat_of_eye``: the eye's R_world_eye quaternion (w, x, y, z) from the quaternion of
    OpenCV's camera rotation R_cv (…, 4), R_world_eye = R_cvᵀ·F: q̄_cv ⊗ q_F = (x, w, −z, y), exact."""
    q = check_trailing("q_cv", q_cv, (4,))
    return jnp.stack([q[..., 1], q[..., 0], -q[..., 3], q[..., 2]], -1)


def opencv_to_eye_frame(R_cv, t_cv):
    """(R, t) of camfit's eye (world → eye) from OpenCV's camera rotation and translation; F is its own inverse."""
    mod = np if isinstance(R_cv, np.ndarray) else jnp
    F = mod.asarray(OPENCV_FLIP, dtype=R_cv.dtype)
    return F @ R_cv, flip_axes(t_cv)
