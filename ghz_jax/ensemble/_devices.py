"""Where the runs of an ensemble are advanced (docs/model.md §12.1).

The device mesh over the run axis and the batching of the members on one device."""

from __future__ import annotations

import jax
import numpy as np


def run_mesh(runs: int) -> jax.sharding.Mesh | None:
    """Mesh that splits the Monte Carlo run axis over the local devices, or ``None`` on one.

    Uses the largest device count that divides ``runs``. Runs never interact, so the result is
    the same on any number of devices (tested with 4 forced host devices). On a CPU, JAX shows
    one device unless told otherwise: ``jax.config.update("jax_num_cpu_devices", n)`` before
    the first computation (``ghz-jax run`` does this, one device per core) makes the cores run
    separate runs at once."""
    devices = jax.local_devices()
    d = max(k for k in range(1, len(devices) + 1) if runs % k == 0)
    return None if d == 1 else jax.sharding.Mesh(np.array(devices[:d]), ("runs",))


def resolve_batching(batching: str, backend: str | None = None) -> str:
    """``"map"`` or ``"vmap"`` for ``RunSpec.batching`` on ``backend`` (default: JAX's).

    The clock kernel's event loops run, under ``vmap``, to the largest trip count in the batch,
    so a vectorised batch costs as much per member as its busiest member (points of tensor
    space with different activity differed by 2.6× at R = 25). On a CPU, a vectorised batch
    is no faster per member than one member alone (measured at R = 100), so ``"auto"``
    advances them one after another there; an accelerator needs the batch to fill it."""
    if batching != "auto":
        return batching
    return "map" if (backend or jax.default_backend()) == "cpu" else "vmap"


def _run_axis(mesh, ndim: int, axis: int) -> jax.sharding.NamedSharding:
    spec = [None] * ndim
    spec[axis] = "runs"
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(*spec))
