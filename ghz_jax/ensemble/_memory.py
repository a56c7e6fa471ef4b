"""The memory a run needs, estimated from its configuration alone before any work starts
(docs/model.md §12.1).

The estimate is of the peak resident memory (RSS) of the process that runs the ensemble, by
part. It builds no lattice-sized array: the lattice side ``n`` and the active-cell count ``V0``
come from :class:`~ghz_jax.model.Geometry` (``V0`` counted row by row), the reset buffers from
:func:`~ghz_jax.model._resets.hit_buffer_sizes` (docs/model.md §5, "Fixed buffer"), so a run of any
size is refused in milliseconds, before anything is allocated.

A run goes through three phases that do not overlap in time, and the peak is the largest:

1. **Initialisation.** XLA compiles the init program, then runs it: each device draws its runs'
   initial clocks, one run at a time. The draws are freed before the next phase.
2. **Stepping.** XLA compiles the chunk program, then the chunks step the state; the step
   temporaries and reset buffers live inside each chunk, the census and snapshots accumulate.
3. **Writing** (``ghz-jax run``, :func:`ghz_jax.io.save_results`). The state is freed; the
   results are stacked into a dataset (a second copy of the snapshots) and its file image.

What lives throughout (the interpreter and modules, the model's host tables, the working sets
the compilations leave in the heap) is counted once. The constants were measured on the CPU
with the clock kernel (BENCHMARKS.md, "Memory estimate against measured peak RSS": within
±20 % of the peak RSS of ``ghz-jax run`` from R = 5 to R = 100); the reference and relaxed
kernels' own bytes per cell enter through :meth:`~ghz_jax.kernels.Kernel.bytes_per_cell`.
"""

from __future__ import annotations

import ctypes
import mmap
import os
from pathlib import Path

import numpy as np

from ..model import Galaxy, Resets, TransitionTensor, layout
from ..model._resets import footprint_reach, hit_buffer_sizes
from ._devices import resolve_batching, run_mesh
from ._spec import RunSpec, n_points

MiB = 2**20
#: The process before the first program: the interpreter, NumPy, JAX and its XLA CPU client,
#: h5py, xarray and ghz_jax's modules (307 MiB after `import ghz_jax.cli`), plus the small
#: programs JAX compiles for the eager operations that build the model's tables (≈ 50 MiB).
#: Measured: 359 MiB at R = 5, where the tables are negligible.
RUNTIME_BYTES = 360 * MiB
#: XLA compiling the init program, apart from its lattice-sized constants: measured 75 MiB at
#: R = 5. It stays resident (the allocator keeps the freed heap) through the run.
COMPILE_INIT_BYTES = 75 * MiB
#: Per box cell while compiling the init program: its lattice-sized constants (the onset
#: probabilities, float32; the initial lattice, uint8; the gather indices XLA folds from them,
#: s32[n·n, 1, 2] and s32[n, n, 1, 3]: 25 bytes per cell) pass through several copies as the
#: program is lowered, folded and compiled (MLIR, HLO literals, LLVM IR, object code).
#: Measured 117 bytes per cell at R = 50 (192 MiB against R = 5's 75), 127 at R = 100.
COMPILE_INIT_CELL = 120
#: XLA compiling the chunk program (the step, its event rounds and the reset sampler), while
#: the initial draws are already freed: measured 250 MiB at R = 5 and R = 25.
COMPILE_CHUNK_BYTES = 250 * MiB
#: Bytes per cell and per slot of the initial draws of one run (the threefry bits, the
#: ``3 + S`` uniforms, the hazards and their cumulative sums, the clocks), on one device:
#: XLA's buffer assignment of the init program gives 20 × (3 + S) with one member per device
#: (100 MB at R = 50, S = 2), and 36 × (3 + S) when the device loops over several members,
#: whose loop keeps one member's outputs apart from the stacked result (178 MB; 210 MB at S = 3).
INIT_SLOT_ONE, INIT_SLOT_LOOP = 20, 36
#: Bytes per slot of the supernova centre buffer in a step (the random bits, the drawn ranks,
#: their cells, the validity flags and the hit flags gathered and set: about seven int32
#: arrays); XLA's buffer assignment of the chunk program: 29 B per slot (468 MiB per device for
#: the 16.9 million slots of ``sn_rate = 100`` at R = 25).
SN_SLOT = 29
#: Bytes per cell of a GRB footprint buffer in a step (rows, columns, flat indices, the
#: annulus test and the hit flags of every footprint cell of every buffered burst); XLA's
#: buffer assignment: 21 B per cell (174 MiB per device for 8.6 million cells, ``grb_radius_kpc
#: = 10`` at R = 50).
GRB_SLOT = 21
#: Bytes per footprint cell of the GRB disc's offsets: two int64 arrays on the host while they
#: are built, two int32 constants of the chunk program and their copies while it is compiled.
GRB_OFFSET = 64
#: The file image of the results is built in memory before it is written: zlib of the
#: snapshots (lattices of five values, TC ages mostly −1) and the census, at most 1 / this
#: of their raw bytes (measured: 35 MB for 1.3 GB of snapshots, 3 %, at the paper's R = 100).
FILE_IMAGE_RATIO = 4
#: The configuration keys each part grows with (the refusal names those of the largest part).
PART_KEYS = {
    "runtime": (),
    "tables": ("grid.cells_per_kpc",),
    "grb_footprints": ("resets.grb_radius_kpc", "grid.cells_per_kpc"),
    "compiler": ("grid.cells_per_kpc",),
    "state": ("run.runs", "the number of tensor points", "grid.cells_per_kpc"),
    "initialisation": ("grid.cells_per_kpc",),
    "step_temporaries": ("grid.cells_per_kpc",),
    "reset_buffers": ("resets.sn_rate", "resets.grb_rate", "resets.grb_radius_kpc",
                      "grid.cells_per_kpc"),
    "census": ("time.t_now", "run.runs"),
    "snapshots": ("run.snapshot_epochs", "run.runs", "grid.cells_per_kpc"),
    "results": ("run.snapshot_epochs", "run.runs", "grid.cells_per_kpc"),
}


def memory_estimate(galaxy: Galaxy, tensor: TransitionTensor, spec: RunSpec,
                    resets: Resets | None = None) -> dict[str, int]:
    """Peak bytes a run needs, by part, from the configuration alone (docs/model.md §12.1).

    No lattice-sized array is built (see the module docstring for the phases). With ``B = n²``
    box cells (``N_z·n²`` on a slab, docs/model.md §17), ``P`` points, ``R`` runs, ``D`` devices (:func:`run_mesh`), ``S`` slots and the
    kernel's ``(state, step)`` bytes per cell (:meth:`~ghz_jax.kernels.Kernel.bytes_per_cell`):

    * ``"runtime"``: the interpreter, the modules and the XLA client (:data:`RUNTIME_BYTES`).
    * ``"tables"``: the model's host tables and device constants, ``(15 + 4·V/B + 12·W)·B``
      (``V`` the active cells, ``V0`` or the colonizable disk's, docs/model.md §16):
      the cell radii (float64), the annulus mask, its flat index (int32 per active cell), the
      onset probabilities (float32 on the device), the initial lattice, the hit mask, and the
      ``W`` weight planes of weighted elements (docs/model.md §15; float64 on the host while
      built, float32 on the device).
    * ``"grb_footprints"``: the GRB disc, ``(2m + 1)²`` bools with ``m`` its radius in cells
      (a ball's layers of them on a slab), and its offsets, 64 B per footprint cell
      (:data:`GRB_OFFSET`).
    * ``"compiler"``: XLA's working sets: the init program's (:data:`COMPILE_INIT_BYTES` +
      :data:`COMPILE_INIT_CELL` per cell), which stays resident, and the chunk program's
      (:data:`COMPILE_CHUNK_BYTES`, stepping phase).
    * ``"state"``: every member's carried state, ``P·R·B·state``.
    * ``"step_temporaries"``: one step's temporaries of the members advanced at once (all of
      them under ``vmap``, else one per device, with a copy of its state when the device holds
      several).
    * ``"reset_buffers"``: the event buffers of those members' steps, :data:`SN_SLOT` bytes per
      supernova slot and :data:`GRB_SLOT` per GRB footprint cell of the buffer
      (:func:`~ghz_jax.model._resets.hit_buffer_sizes`); 8 bytes per cell (uniforms and flags) for
      independent hits.
    * ``"census"``: the census, ``P·R·(t_now + 1)`` rows of 4 int32 (twice, GHZ and outer
      region, on a colonizable disk), and one chunk's census on the device and its host copy.
    * ``"snapshots"``: ``len(epochs)·P·R·B`` lattices (uint8) and TC ages (int16, int32 from
      t_now = 32 768), and while one is taken its int32 ages on the device and the host.
    * ``"initialisation"``: the initial draws, ``D·B·(3 + S)`` × :data:`INIT_SLOT_ONE` (one
      member per device) or :data:`INIT_SLOT_LOOP` bytes, *beyond* the stepping phase's parts
      (chunk compiler, step temporaries, reset buffers, census, snapshots): the phases never
      coexist, so only the larger counts, and this part is 0 when the stepping phase is.
    * ``"results"``: writing the results, beyond the larger of the two phases before: the
      snapshots twice (kept, and stacked into the dataset), the census with V/V0 (float64) and
      the file image, at most ``1/FILE_IMAGE_RATIO`` of their raw bytes; the state is freed by
      then. 0 unless the snapshots outweigh the state and the initial draws.

    Args:
        galaxy: the setting; its lattice side ``n``, active cells and ``t_now`` set the sizes.
        tensor: one tensor or a batch of points (its slot count ``S`` and spread enter).
        spec: runs, batching, kernel, chunk length and snapshot epochs.
        resets: the reset events (default :class:`~ghz_jax.model.Resets`); their rates and the
            GRB radius size the event buffers.

    Returns:
        Bytes (int) by part, the keys above, and their sum ``"total"``: the peak RSS.
    """
    resets = Resets() if resets is None else resets
    geo = galaxy.geometry
    box, V0, T = geo.n_cells, geo.n_active, galaxy.t_now  # all layers of a slab (§17)
    S = layout(tensor).n_slots
    weighted = len(galaxy.weights.weighted(tensor.elements, geo))
    regions = 2 if geo.beyond_ghz else 1  # census rows of the GHZ, and of the outer region
    P, R = n_points(tensor) or 1, spec.runs
    mesh = run_mesh(R)
    devices = 1 if mesh is None else mesh.devices.size
    vectorised = resolve_batching(spec.batching) == "vmap"
    per_device = P * R // devices  # members each device holds
    at_once = P * R if vectorised else devices  # members whose step temporaries coexist
    per_cell, temp_cell = spec.kernel.bytes_per_cell(tensor)
    member_copy = per_cell if not vectorised and per_device > 1 else 0

    if resets.correlated:
        cap_sn, cap_grb, footprint = hit_buffer_sizes(resets, galaxy)
        m = int(resets.grb_radius_kpc * geo.cells_per_kpc)
        ball = 2 * footprint_reach(resets.grb_radius_kpc * geo.cells_per_kpc, geo.layers) + 1
        discs = ball * (2 * m + 1) ** 2 + GRB_OFFSET * footprint
        events = SN_SLOT * cap_sn + GRB_SLOT * cap_grb * footprint
    else:
        discs, events = 0, 8 * box

    age_bytes = 2 if T < 2**15 else 4
    epochs = len(spec.snapshot_epochs)
    chunk = min(spec.chunk_steps, T)
    snap_bytes = epochs * P * R * box * (1 + age_bytes)  # kept: the lattices and TC ages
    rows = P * R * (T + 1) * regions  # census rows
    # Phase 2, stepping: on top of the state.
    stepping = {
        "step_temporaries": at_once * box * (temp_cell + member_copy),
        "reset_buffers": at_once * events,
        "census": (rows + 2 * P * R * chunk * regions) * 4 * 4,
        "snapshots": snap_bytes + (P * R * box * 8 if epochs else 0),
    }
    state = P * R * box * per_cell  # chunks donate their input state
    phase_step = state + sum(stepping.values())
    # Phase 1, initialisation: the chunk program is not compiled yet.
    init_slot = INIT_SLOT_LOOP if per_device > 1 else INIT_SLOT_ONE
    phase_init = state + devices * box * init_slot * (3 + S) - COMPILE_CHUNK_BYTES
    # Phase 3, writing the results: the state is freed; the snapshots are stacked into a second
    # copy, V/V0 (float64) joins the census, and the file image (zlib) is built in memory.
    raw = 2 * snap_bytes + rows * (16 + 8)
    phase_write = raw + (snap_bytes + rows * 24) // FILE_IMAGE_RATIO
    parts = {
        "runtime": RUNTIME_BYTES,
        "tables": (15 + 12 * weighted) * box + 4 * V0,
        "grb_footprints": discs,
        "compiler": COMPILE_INIT_BYTES + COMPILE_INIT_CELL * box + COMPILE_CHUNK_BYTES,
        "state": state,
        **stepping,
        "initialisation": max(0, phase_init - phase_step),
        "results": max(0, phase_write - max(phase_init, phase_step)),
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


def _resident() -> int:
    """Bytes this process holds now (``VmRSS``), or 0 if unknown."""
    try:
        for line in Path(f"/proc/{os.getpid()}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def check_memory(est: dict[str, int], limit: int | None) -> None:
    """Refuse (``MemoryError``, one line naming the parts and the keys to reduce) an estimate
    above ``limit`` bytes.

    Args:
        est: from :func:`memory_estimate`.
        limit: the most the run may take, bytes (``run.memory_limit_gb``); ``None``: the memory
            available now plus the part of the ``"runtime"`` this process already holds (it is
            resident, so not in ``MemAvailable``).

    Raises:
        MemoryError: ``est["total"] > limit``; the message lists the parts of at least 1 % of
            the total, largest first, and the configuration keys the largest grows with.
    """
    if limit is None:
        limit = available_memory() + min(est.get("runtime", 0), _resident())
    if est["total"] <= limit:
        return
    parts = sorted(((v, k) for k, v in est.items() if k != "total" and v > 0), reverse=True)
    big = [(v, k) for v, k in parts if v >= est["total"] / 100]  # the rest lumped together
    shown = ", ".join(f"{k} {v / 2**30:.2f} GiB" for v, k in big)
    if len(big) < len(parts):
        shown += f", others {sum(v for v, _ in parts[len(big):]) / 2**30:.2f} GiB"
    largest = parts[0][1]
    keys = PART_KEYS.get(largest, ()) or ("run.runs", "grid.cells_per_kpc")
    raise MemoryError(
        f"this run needs about {est['total'] / 2**30:.2f} GiB ({shown}) but "
        f"{limit / 2**30:.2f} GiB is available: reduce {', '.join(keys)} (the largest part, "
        f"{largest}, grows with {'it' if len(keys) == 1 else 'them'})"
    )


def release_freed() -> None:
    """Give the memory that the C heap keeps after frees back to the system (glibc's
    ``malloc_trim``; elsewhere nothing).

    A slot's state leaves (tens of MB each) are carved from malloc's heap, which keeps them
    once freed; the writing phase then maps its copies afresh beside them. At the ``paper``
    preset that put 1.3 GB on the peak RSS (4.8 GB) until the freed state was returned."""
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):  # not glibc
        return
    trim(0)


def empty_small_pages(shape: tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised array of ``shape`` and ``dtype`` in new anonymous memory of ordinary
    (4 KiB) pages, for a large array written once and read once.

    NumPy asks for transparent huge pages for arrays of 4 MiB or more; where the kernel then
    compacts memory to find each one at its first touch (``defrag = madvise``, as on the
    machine of BENCHMARKS.md), a 2 MiB page took ≈ 5 ms: writing the ``paper`` preset's
    1.3 GB of snapshots into such an array took 3.9 s, into ordinary pages 1.0 s."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape, dtype=np.int64))
    flags = {"flags": mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS} if hasattr(mmap, "MAP_ANONYMOUS") else {}
    buf = mmap.mmap(-1, max(count * dtype.itemsize, 1), **flags)
    # The array itself is the base of its views (as np.empty's would be).
    return np.ndarray(shape, dtype, buffer=buf)
