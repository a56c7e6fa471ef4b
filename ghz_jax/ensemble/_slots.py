"""The members of an ensemble held in slots, each advanced by a call of its own (docs/model.md
§12.1).

On a CPU the members of one device advance one after another (``batching = "map"``). In one
program, each member's state is copied out of the stacked ``(points, runs, ...)`` arrays into a
temporary that the program allocates afresh at every call, and back: at R = 100, 2000 steps of
10 runs on two devices took 17.6 s so, with 4 × 10⁵ page faults, and 10.2 s as five calls of
one run per device. So the driver holds the state as *slots*: one point and one run per
device each, all advanced in place (donated) by calls of the same compiled program. Slot ``j``
holds on device ``d`` the run ``d·L + j`` (``L`` runs per device), so that each device keeps the
block of runs it holds in the stacked layout. Stacked arrays are rebuilt on the host only where the whole
batch is read: snapshots, checkpoints, the kernel's counters. The histories are bitwise those
of one program (each member's step and keys are the same).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np


class Slot(NamedTuple):
    """Which members one slot holds: ``points`` ``(p,)`` and ``runs`` ``(r,)`` int indices into
    the stacked ``(points, runs)`` axes; its state's leaves are ``(p, r, ...)``."""

    points: np.ndarray
    runs: np.ndarray


def slot_layout(points: int, runs: int, devices: int, one_by_one: bool) -> list[Slot]:
    """The slots of a batch: one per point and run of a device when the members of a device
    advance one after another (``one_by_one``), else one slot of the whole batch."""
    if not one_by_one:
        return [Slot(np.arange(points), np.arange(runs))]
    per_device = runs // devices
    return [Slot(np.array([p]), np.arange(devices) * per_device + j)
            for p in range(points) for j in range(per_device)]


def _whole(layout: list[Slot]) -> bool:
    return len(layout) == 1


def take_runs(keys, slot: Slot):
    """A slot's ``(r, ...)`` rows of a ``(runs, ...)`` array."""
    return keys[slot.runs]


def take_points(batch, slot: Slot):
    """A slot's points of a batch of tensors (every leaf ``(points, ...)``)."""
    return jax.tree.map(lambda x: x[slot.points], batch)


def take(states, layout: list[Slot], slot: Slot):
    """A slot's members of stacked states (every leaf ``(points, runs, ...)``)."""
    if _whole(layout):
        return states
    return jax.tree.map(lambda x: x[slot.points][:, slot.runs], states)


def gather(values: list, layout: list[Slot], out=None):
    """Per-slot pytrees (leaves ``(p, r, ...)``) as one pytree of stacked NumPy arrays
    ``(points, runs, ...)``, written into ``out`` (such a pytree) when given."""
    if _whole(layout) and out is None:
        return jax.tree.map(np.asarray, values[0])
    P = max(int(s.points.max()) for s in layout) + 1
    R = max(int(s.runs.max()) for s in layout) + 1

    if out is None:
        out = jax.tree.map(lambda x, *_: np.empty((P, R) + np.shape(x)[2:], x.dtype), *values)

    def stack(into, *leaves):
        for s, leaf in zip(layout, leaves):
            into[s.points[:, None], s.runs[None, :]] = np.asarray(leaf)
        return into

    return jax.tree.map(stack, out, *values)
