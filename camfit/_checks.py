"""Input checks shared by the public functions.

Every check raises ``ValueError`` with one sentence that names the argument and
the problem. Checks on *values* (not shapes) only run on concrete arrays: under
``jit``/``vmap``/``grad`` the values are tracers and the check is skipped, so the
functions stay traceable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax._src import core as _jax_core   # a tracer's concrete value has no public spelling

_to_concrete_value = getattr(_jax_core, "to_concrete_value", None)


def as_float_array(name: str, x) -> jax.Array:
    """Return ``x`` as a floating JAX array (integers become the default float)."""
    if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
        return x      # already one (``jnp.asarray`` would return it too, after a dispatch)
    try:
        arr = jnp.asarray(x)
    except (TypeError, ValueError) as err:
        raise ValueError(f"argument `{name}` must be an array of numbers, got {type(x).__name__}.") from err
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        if jnp.issubdtype(arr.dtype, jnp.complexfloating) or arr.dtype == jnp.bool_:
            raise ValueError(f"argument `{name}` must be real numbers, got dtype {arr.dtype}.")
        arr = arr.astype(jnp.result_type(float))
    return arr


def check_trailing(name: str, x, trailing: tuple[int, ...], *, finite: bool = False, host: bool = False) -> jax.Array:
    """Convert ``x`` and check that its last axes are ``trailing``; leading axes are batch axes.

    ``finite=True`` also refuses NaN or infinite values (``check_finite``: concrete values only).
    ``host=True`` leaves a float numpy array on the host as it is (for a caller that hands it straight to a
    compiled executable, with no array dispatches before it).
    """
    arr = x if host and isinstance(x, np.ndarray) and x.dtype.kind == "f" else as_float_array(name, x)
    k = len(trailing)
    if arr.ndim < k or tuple(arr.shape[arr.ndim - k :]) != tuple(trailing):
        want = "(*batch, " + ", ".join(str(t) for t in trailing) + ")" if k else "(*batch,)"
        raise ValueError(f"argument `{name}` must have shape {want}, got shape {tuple(arr.shape)}.")
    if finite:
        check_finite(name, arr)
    return arr


def broadcast_named(**arrays) -> list[jax.Array]:
    """``jnp.broadcast_arrays`` of the named arrays, with a ValueError naming them when they do not broadcast."""
    try:
        return jnp.broadcast_arrays(*arrays.values())
    except ValueError as err:
        names = ", ".join(f"`{k}` {tuple(jnp.shape(v))}" for k, v in arrays.items())
        raise ValueError(f"arguments {names} have batch shapes that do not broadcast together.") from err


def is_concrete(x) -> bool:
    """True when ``x`` holds values now (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def any_traced(*xs) -> bool:
    """True when any array among ``xs`` (pytrees; None allowed) is a tracer: the caller is being traced."""
    return any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(xs))


def concrete_values(xs: tuple):
    """``xs`` (arrays or None) with each tracer replaced by its value where it has one now (a tracer of
    ``grad``/``jvp`` over values), or None where some has none (inside ``jit``/``vmap``)."""
    out = []
    for x in xs:
        if isinstance(x, jax.core.Tracer):
            x = None if _to_concrete_value is None else _to_concrete_value(x)
            if x is None:
                return None
        out.append(x)
    return tuple(out)


def check_finite(name: str, x) -> None:
    """Raise if a concrete ``x`` holds NaN or infinity.

    The one finiteness check of the public functions. Under ``jit``/``vmap``/``grad``
    the values are not known and nothing is checked: NaN in gives NaN out (it is never
    turned into a plausible number), and the caller tests the result with ``jnp.isfinite``.
    """
    if x is None or not is_concrete(x):
        return
    a = np.asarray(x)
    if a.dtype.kind in "fc" and not bool(np.all(np.isfinite(a))):
        raise ValueError(f"argument `{name}` holds NaN or infinite values.")


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> tuple[jax.Array, jax.Array]:
    """Euclidean norm with a finite gradient at zero.

    Returns ``(norm, is_zero)``. Uses the "double where" guard: the squared norm
    is replaced by 1 before the square root where it is zero, so neither the
    value nor the gradient of the discarded branch can be NaN.
    """
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    zero = sq == 0
    safe_sq = jnp.where(zero, jnp.ones_like(sq), sq)
    return jnp.where(zero, jnp.zeros_like(sq), jnp.sqrt(safe_sq)), zero
