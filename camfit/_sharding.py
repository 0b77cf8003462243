"""Batches laid out over devices with ``jax.sharding``: the one home of the batch layout and its padding.

camfit's batched entry points (``fit_pose_batch``, ``fit_batch``, the batched
``calibrate_stereo_fast``, ``project``, ``project_fast``) run on JAX's own
distributed machinery, nothing of camfit's: a batch whose leading axis is laid
out over several devices (``NamedSharding(Mesh(devices, ("batch",)), P("batch"))``,
as ``shard_batch`` makes it, or any ``NamedSharding`` that splits axis 0) is
fitted where it lies, by one program compiled with matching input and output
shardings, in which each device fits its own part (``shard_map``: no
communication between devices), and the results come back laid out the same
way (no gather).

JAX cannot split an axis unevenly, so a batch of B problems over n devices
with B not a multiple of n cannot be laid out by itself. The entry points'
``devices=`` argument takes such a batch as it is: it is padded to the next
multiple of n with copies of its last problem (valid data: nothing NaN, no
extra iterations), fitted sharded, and cut back to B. The cut result cannot be
split evenly either; JAX leaves it replicated on the devices.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


def _device_list(devices) -> list:
    devs = list(jax.devices() if devices is None else devices)
    if not devs or not all(isinstance(d, jax.Device) for d in devs):
        raise ValueError("argument `devices` must be a non-empty sequence of jax devices (e.g. jax.devices()).")
    if len(set(devs)) != len(devs):
        raise ValueError("argument `devices` names a device more than once.")
    return devs


def batch_sharding(devices=None) -> NamedSharding:
    """The layout of a batch over ``devices`` (default ``jax.devices()``): axis 0 split over a 1-D mesh."""
    return NamedSharding(Mesh(np.array(_device_list(devices), dtype=object), (BATCH_AXIS,)),
                         PartitionSpec(BATCH_AXIS))


def replicated(sharding: NamedSharding) -> NamedSharding:
    """The same devices, every one holding the whole array (for arguments shared by all problems)."""
    return NamedSharding(sharding.mesh, PartitionSpec())


def _leading(tree) -> int:
    sizes = {int(np.shape(x)[0]) for x in jax.tree.leaves(tree) if np.ndim(x) > 0}
    if not sizes:
        raise ValueError("argument `x` must hold arrays with a leading batch axis.")
    if len(sizes) > 1:
        raise ValueError(f"argument `x` holds arrays of different batch sizes {sorted(sizes)}.")
    return sizes.pop()


def shard_batch(x, devices=None):
    """Lay ``x`` (an array, or a pytree of arrays with one leading batch axis) over ``devices``.

    ``devices``: a sequence of jax devices, default ``jax.devices()`` (every
    device of every process; in a multi-process run pass ``jax.local_devices()``
    to lay out this process's own part). Returns ``jax.Array``s split along axis
    0 with ``NamedSharding(Mesh(devices, ("batch",)), PartitionSpec("batch"))``;
    camfit's batched entry points take them and return results laid out the
    same way. The batch size must be a multiple of the number of devices (JAX
    splits axes evenly only); for any other size pass the batch unsharded with
    the entry point's ``devices=`` argument, which pads and unpads it.
    """
    sharding = batch_sharding(devices)
    n = sharding.mesh.size
    B = _leading(x)
    if B % n:
        raise ValueError(f"argument `x` has a batch of {B}, not a multiple of the {n} devices; pass it unsharded "
                         f"with the entry point's `devices=` argument (it pads and unpads), or pad it to "
                         f"{-(-B // n) * n}.")
    return jax.device_put(x, sharding)


def input_sharding(*arrays) -> NamedSharding | None:
    """The batch layout of the first input split along axis 0 over several devices, or None.

    Only ``NamedSharding`` layouts are recognised; the spec is reduced to its
    first entry, so the layout applies to arrays of any rank with that leading axis.
    """
    for a in arrays:
        s = getattr(a, "sharding", None)
        if (isinstance(s, NamedSharding) and isinstance(a, jax.Array) and a.ndim > 0 and len(s.spec) > 0
                and s.spec[0] is not None and s.mesh.size > 1):
            return NamedSharding(s.mesh, PartitionSpec(s.spec[0]))
    return None


class BatchLayout(NamedTuple):
    """How an entry point lays out a batch: its ``sharding``, the real batch ``size`` and the ``padded`` size."""

    sharding: NamedSharding
    size: int
    padded: int


def batch_layout(size: int, devices=None, *inputs) -> BatchLayout | None:
    """The layout for a batch of ``size`` problems: over ``devices`` when given (padded to a multiple of
    their number), else the inputs' own batch layout, else None (one device, as JAX places it)."""
    if devices is not None:
        sharding = batch_sharding(devices)
    else:
        sharding = input_sharding(*inputs)
        if sharding is None:
            return None
    n = _axis_size(sharding)
    return BatchLayout(sharding, int(size), -(-int(size) // n) * n)


def _axis_size(sharding: NamedSharding) -> int:
    names = sharding.spec[0]
    names = names if isinstance(names, tuple) else (names,)
    return int(np.prod([sharding.mesh.shape[k] for k in names]))


def pad_batch(x, padded: int):
    """Pad axis 0 of every array in ``x`` to ``padded`` with copies of its last entry (a valid problem)."""
    def pad(a):
        k = padded - a.shape[0]
        if k <= 0:
            return a
        if isinstance(a, np.ndarray):
            return np.concatenate([a, np.repeat(a[-1:], k, 0)], 0)
        return jnp.concatenate([a, jnp.repeat(a[-1:], k, 0)], 0)
    return jax.tree.map(pad, x)


def unpad_batch(x, size: int):
    """The first ``size`` entries along axis 0 of every array in ``x`` (the inverse of ``pad_batch``)."""
    return jax.tree.map(lambda a: a if a.shape[0] == size else a[:size], x)


def place_batch(layout: BatchLayout, x):
    """Pad ``x`` (arrays with the batch leading) to the layout's size and lay it out."""
    return jax.device_put(pad_batch(x, layout.padded), layout.sharding)


def place_shared(layout: BatchLayout, x):
    """Put ``x`` (arguments shared by every problem) whole on each of the layout's devices."""
    return jax.device_put(x, replicated(layout.sharding))


def broadcast_batch(layout: BatchLayout, x, shape: tuple):
    """``jnp.broadcast_to(x, shape)`` (shape's leading axis the padded batch) made on the devices, each
    materialising only its own part."""
    return jax.jit(lambda a: jnp.broadcast_to(a, shape), out_shardings=layout.sharding)(place_shared(layout, x))


def per_device(fn, sharding: NamedSharding, shared: tuple = ()):
    """``fn`` (arrays with the batch leading in, and out) run on each device's part of the batch on its own.

    A ``shard_map`` over the layout's mesh: every device runs ``fn`` on its
    part, with no communication between devices (a fit's loop then stops when
    the device's own problems are done, and no collective can wait on a
    device whose threads are busy). ``shared``: per argument, True where it is
    the same for every problem (held whole on each device).
    """
    batch, whole = PartitionSpec(sharding.spec[0]), PartitionSpec()

    def specs(n):
        flags = tuple(shared) + (False,) * (n - len(shared))
        return tuple(whole if f else batch for f in flags)

    def run(*args):
        return jax.shard_map(fn, mesh=sharding.mesh, in_specs=specs(len(args)), out_specs=batch,
                             check_vma=False)(*args)
    return run


def finish(layout: BatchLayout | None, out):
    """Cut a result back to the real batch size (a no-op for an even batch: its layout is kept)."""
    return out if layout is None or layout.padded == layout.size else unpad_batch(out, layout.size)


ACCELERATORS = ("gpu", "cuda", "rocm", "tpu")


def to_host(tree):
    """``jax.device_get`` of a program's results: on the CPU, each leaf's ``np.asarray`` (a third of
    device_get's time for a fit's ~14 small leaves, whose copies it starts and waits on one by one)."""
    leaves = jax.tree_util.tree_leaves(tree)
    if leaves and all(isinstance(x, jax.Array) for x in leaves) and \
            all(d.platform == "cpu" for d in leaves[0].devices()):
        return jax.tree.map(np.asarray, tree)
    return jax.device_get(tree)


def compute_dtype(given, requested=None, devices=None, *inputs):
    """The dtype a fast path computes in: ``requested`` when given; else float32 where the batch runs on an
    accelerator (``devices``, else the inputs' devices, else JAX's default backend), whose float64 runs
    at a small fraction of its float32 speed (the error of float32 against float64 is measured in
    BENCHMARKS.md); else ``given`` (the inputs' own float dtype)."""
    if requested is not None:
        return jnp.dtype(requested)
    if devices is not None:
        platform = _device_list(devices)[0].platform
    else:
        arrs = [a for a in inputs if isinstance(a, jax.Array) and not isinstance(a, jax.core.Tracer)]
        platform = next(iter(arrs[0].devices())).platform if arrs else jax.default_backend()
    return jnp.dtype(jnp.float32) if platform in ACCELERATORS else jnp.dtype(given)


def request_devices(n: int) -> list:
    """The first ``n`` of ``jax.devices()``. Before JAX has started, on a CPU with fewer devices, asks XLA for
    ``n`` CPU devices (``jax_num_cpu_devices``) and more CPU threads than devices (``PJRT_NPROC``; see
    docs/scaling.md, "CPU threads"); an accelerator's devices are as they are."""
    import os

    n = int(n)
    if n < 1:
        raise ValueError(f"argument `devices` must be at least 1, got {n}.")
    if n > 1:
        os.environ.setdefault("PJRT_NPROC", str(max(os.cpu_count() or 1, n) + 2))
        try:
            jax.config.update("jax_num_cpu_devices", n)
        except RuntimeError:   # JAX has started: its devices are what they are
            pass
    devs = jax.devices()
    if len(devs) < n:
        raise ValueError(f"argument `devices` asks for {n} devices; JAX sees {len(devs)} ({devs[0].platform}); on a "
                         f"CPU start with XLA_FLAGS=--xla_force_host_platform_device_count={n}.")
    return devs[:n]


__all__ = ["shard_batch", "batch_sharding", "BATCH_AXIS"]
