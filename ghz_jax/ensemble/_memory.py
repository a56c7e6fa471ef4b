"""The memory a run needs, estimated before any work starts (docs/model.md §12.1)."""

from __future__ import annotations

from pathlib import Path

from ..model import Galaxy, TransitionTensor, layout
from ._devices import resolve_batching, run_mesh
from ._spec import RunSpec, n_points


def memory_estimate(galaxy: Galaxy, tensor: TransitionTensor, spec: RunSpec) -> dict[str, int]:
    """Bytes a run needs, by part (checked before any work starts, docs/model.md §12.1).

    Args:
        galaxy: the setting; its lattice side ``n`` and ``t_now`` set the sizes.
        tensor: one tensor or a batch of points (its slot count and spread enter).
        spec: runs, batching, kernel and snapshot epochs.

    Returns:
        Bytes (int) by part: ``"state"``, ``"step_temporaries"``, ``"initialisation"``,
        ``"compiler"``, ``"census"``, ``"snapshots"``, and their sum ``"total"``.
    """

    box = galaxy.geometry.n ** 2
    S = layout(tensor).n_slots
    P, R = n_points(tensor) or 1, spec.runs
    # Members whose step temporaries are alive at once: the whole batch under vmap, else one
    # per device (plus the slice of the stacked state it works on).
    mesh = run_mesh(R)
    devices = 1 if mesh is None else mesh.devices.size
    vectorised = resolve_batching(spec.batching) == "vmap"
    at_once = P * R if vectorised else devices
    per_cell, temp_cell = spec.kernel.bytes_per_cell(S, tensor.spread)
    # Initialisation runs one run at a time; its draws and hazards (measured ≈ 150 B/cell).
    init_cell = 40 * (3 + S)
    age_bytes = 2 if galaxy.t_now < 2**15 else 4
    parts = {
        "state": P * R * box * per_cell,  # chunks donate their input state
        "step_temporaries": at_once * box * (temp_cell + (0 if vectorised else per_cell)),
        "initialisation": devices * box * init_cell,
        "compiler": 400 * 2**20,  # XLA's own working set, measured at every lattice size
        "census": P * R * (galaxy.t_now + 1) * 4 * 4,
        "snapshots": len(spec.snapshot_epochs) * P * R * box * (1 + age_bytes),
    }
    parts["total"] = sum(parts.values())
    return parts


def available_memory() -> int:
    """Bytes of memory available now (``MemAvailable``), or 8 GiB if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 8 * 2**30


def check_memory(est: dict[str, int], limit: int | None) -> None:
    """Refuse (``MemoryError``, naming the parts) an estimate above ``limit`` bytes (default:
    the memory available)."""
    limit = available_memory() if limit is None else limit
    if est["total"] > limit:
        parts = ", ".join(f"{k} {v / 2**30:.2f} GiB" for k, v in est.items() if k != "total")
        raise MemoryError(
            f"this run needs about {est['total'] / 2**30:.2f} GiB ({parts}) but "
            f"{limit / 2**30:.2f} GiB is available: reduce run.runs, the number of tensor "
            "points, grid.cells_per_kpc or run.snapshot_epochs"
        )
