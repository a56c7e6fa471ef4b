"""Checkpoints of a running ensemble (docs/model.md §12.1).

The state after a chunk, written atomically and durably (``fsync`` of the file, then of its
directory), and proved on resume: the file carries a SHA-256 over every stored array (name,
dtype, shape and bytes), ``t_done`` and the configuration's fingerprint, and the state it holds
must satisfy the model's invariants (lattice values, census rows, ``t_done``). A checkpoint
that fails any check is refused with a :class:`~ghz_jax.model.ParameterError`, never resumed.

Every file this package writes (checkpoints here, results and atlas files in :mod:`ghz_jax.io`)
goes through :func:`write_atomically`: the HDF5 file is built in memory and only its finished
bytes touch the disk, so a full disk, a file-size limit or a read-only or vanished directory is
one plain ``OSError`` naming the file, with the previous file intact and no temporary left
behind (issue #13 D3: HDF5 failing inside its own clean-up flooded stderr and crashed)."""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import io
import json
import os
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from ..model import INERT, ParameterError, Problem

#: The ``format`` attribute of a checkpoint file (3: the event kernel's ``slot`` holds the
#: event step of a cell outside its calendar, which a state of format 2 does not).
FORMAT = "ghz_jax-checkpoint-3"
#: Configuration keys that cannot change a result (docs/model.md §12.1): a run may resume
#: under other values of them.
_NOT_RESULT = {"run": ("chunk_steps", "batching", "memory_limit_gb"), "output": None}
_AFRESH = "remove the file to start afresh"
#: Who is told that a checkpoint was accepted (:func:`resume_notice`): ``callback(path, t_done)``.
_RESUME_NOTICE: contextvars.ContextVar = contextvars.ContextVar("ghz_jax_resume_notice", default=None)


@contextlib.contextmanager
def resume_notice(callback):
    """Within the ``with`` block, ``callback(path, t_done)`` is called once a checkpoint has
    passed every check (checksum, configuration, shapes, the model's invariants) and is about to
    be resumed: never for a checkpoint that is refused (docs/model.md §12.1).

    Args:
        callback: called with the checkpoint's path and the step it holds.
    """
    token = _RESUME_NOTICE.set(callback)
    try:
        yield
    finally:
        _RESUME_NOTICE.reset(token)


# ----------------------------------------------------------------------------- writing files
def write_atomically(path, data, what: str) -> Path:
    """Write ``data`` to ``path`` atomically and durably (docs/model.md §12.1, §12.2).

    The bytes go to ``<path>.tmp``, which is ``fsync``-ed and renamed over ``path`` (then the
    directory is ``fsync``-ed): ``path`` is the complete new file or the previous one, even
    across a crash. Callers build an HDF5 file in memory (:func:`hdf5_image`), so a failed
    write (a full disk, a file-size limit, a read-only or vanished directory) is a plain
    ``OSError`` raised here, never an error inside the HDF5 library.

    Args:
        path: the target file.
        data: its complete contents (bytes-like).
        what: what the file is, for the message (``"the checkpoint"``).

    Returns:
        ``path``, as a :class:`~pathlib.Path`.

    Raises:
        OSError: the write failed: one line naming ``path`` and the reason, saying whether the
            previous ``path`` is still in place (it is never touched by a failed write); the
            ``errno`` is that of the failure, and the temporary is removed.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        _write_file(tmp, data)
        os.replace(tmp, path)
    except BaseException as e:
        left = _remove(tmp)
        if isinstance(e, OSError):
            raise _write_error(path, what, e, left) from e
        raise
    _fsync_dir(path)  # and the new name survives a crash too
    return path


def _write_file(tmp: Path, data) -> None:
    """Write ``data`` to a new file ``tmp`` and ``fsync`` it: the bytes are on disk before a
    name points at them."""
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def hdf5_image(fill) -> memoryview:
    """The bytes of the HDF5 file that ``fill(f)`` writes into an open, empty
    :class:`h5py.File`, built in memory: no HDF5 write can fail on the disk (docs/model.md §12)."""
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        fill(f)
    return buf.getbuffer()


def _remove(tmp: Path) -> str:
    """Remove a temporary file; ``""``, or what keeps it there, for a message."""
    try:
        tmp.unlink(missing_ok=True)
    except OSError as e:
        return f"; {tmp} could not be removed ({e.strerror or e})"
    return ""


def _write_error(path: Path, what: str, e: OSError, left: str = "") -> OSError:
    """The one-line ``OSError`` of a failed write of ``path`` (``e``: the failure)."""
    reason = e.strerror or _first_line(e)
    if not path.parent.is_dir():
        reason += f" (its directory {path.parent} does not exist)"
    kept = "the previous file is unchanged" if path.is_file() else "nothing was written"
    err = OSError(f"cannot write {what} {path}: {reason}; {kept}{left}")
    err.errno = e.errno
    return err


def _first_line(e: BaseException) -> str:
    return next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)


# ----------------------------------------------------------------------------- checkpoints
def _refuse(path, message: str) -> ParameterError:
    """The one-line refusal of the checkpoint at ``path``."""
    return ParameterError("Checkpoint", [Problem("checkpoint", message, source=str(path), show_value=False)])


def _result_part(config: dict) -> dict:
    """``config`` less the keys that cannot change a result (chunking, batching, outputs)."""
    config = json.loads(json.dumps(config, default=str))
    for section, keys in _NOT_RESULT.items():
        if keys is None:
            config.pop(section, None)
        elif isinstance(config.get(section), dict):
            for k in keys:
                config[section].pop(k, None)
    return config


def _setting(galaxy, resets) -> dict:
    """The galaxy and reset events in full, as JSON-ready values (tables row by row)."""
    setting = {"galaxy": repr(galaxy.geometry), "t_now": galaxy.t_now,
               "sfr": [galaxy.sfr.age_gyr.tolist(), galaxy.sfr.value.tolist()],
               "amr": [galaxy.amr.age_gyr.tolist(), galaxy.amr.value.tolist()],
               "habitability": repr(galaxy.habitability), "resets": repr(resets)}
    if galaxy.weights != type(galaxy.weights)():
        # Only when set, so that the checkpoints of settings without weights stay valid.
        setting["weights"] = repr(galaxy.weights)
    return setting


def _fingerprint(galaxy, tensor, resets, spec, config) -> str:
    """A string that changes whenever anything that determines the result changes, and only
    then: not with ``run.chunk_steps`` or ``run.batching`` (the results do not depend on them)."""

    t = jax.tree.map(lambda x: np.asarray(x).tolist(), tensor)
    return json.dumps(
        {
            **_setting(galaxy, resets),
            "tensor": [t.elements, t.tau_myr, t.dtau_myr, t.reset, t.spread, t.conversion,
                       t.waiting],
            "runs": spec.runs, "seed": spec.seed, "first_run": spec.first_run, "kernel": spec.kernel.result_key(),
            "epochs": spec.snapshot_epochs, "config": _result_part(config),
        },
        sort_keys=True,
        default=str,
    )


def _leaf_names(tree) -> list[str]:
    """``state/<field>[/<field>…]`` dataset name of every leaf of a state pytree."""
    paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    return ["state/" + "/".join(str(getattr(k, "name", k)) for k in path) for path, _ in paths]


def _checksum(arrays: dict[str, np.ndarray], t_done: int, fingerprint: str) -> str:
    """SHA-256 over every array (name, dtype, shape, bytes, in name order), ``t_done`` and the
    fingerprint."""
    h = hashlib.sha256()
    h.update(json.dumps([FORMAT, int(t_done), fingerprint]).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path``'s directory durable (where the platform allows it)."""
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _save_checkpoint(path, fingerprint, states, t_done, cen, snaps):
    """Write the state after a chunk to ``path`` (:func:`write_atomically`); a failed write
    raises a one-line ``OSError`` that says whether the previous checkpoint is kept."""
    path = Path(path)
    arrays = {name: np.asarray(leaf) for name, leaf in zip(_leaf_names(states), jax.tree.leaves(states))}
    arrays["census"] = np.asarray(cen[:, :, : t_done + 1])
    for epoch, d in snaps.items():
        for name, arr in d.items():
            arrays[f"snapshots/{epoch}/{name}"] = np.asarray(arr)

    def fill(f):
        f.attrs["format"] = FORMAT
        f.attrs["fingerprint"] = fingerprint
        f.attrs["t_done"] = t_done
        f.attrs["sha256"] = _checksum(arrays, t_done, fingerprint)
        for name, arr in arrays.items():
            f.create_dataset(name, data=arr, compression="lzf")

    try:
        write_atomically(path, hdf5_image(fill), "the checkpoint")
    except OSError as e:
        if not path.is_file():
            raise
        err = OSError(f"{e}: rerun the same command to resume from it")
        err.errno = e.errno
        raise err from e


def _read_all(f: h5py.File) -> dict[str, np.ndarray]:
    """Every dataset of an open file, by its full name."""
    arrays = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            arrays[name] = obj[...]

    f.visititems(visit)
    return arrays


def _read_checkpoint(path, fingerprint):
    """``(t_done, arrays)`` of a checkpoint whose format, configuration and checksum hold. A
    fingerprint that differs is told apart from a damaged one by the checksum over the stored
    fingerprint."""
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: f.attrs.get(k) for k in ("format", "fingerprint", "t_done", "sha256")}
            if not (isinstance(attrs["format"], str) and attrs["format"] == FORMAT
                    and isinstance(attrs["fingerprint"], str) and isinstance(attrs["sha256"], str)):
                raise _refuse(path, f"is not a ghz_jax checkpoint (no {FORMAT!r} format attribute, "
                              f"perhaps a results file or an older checkpoint); {_AFRESH}")
            arrays, t_done = _read_all(f), int(attrs["t_done"])
            if attrs["fingerprint"] != fingerprint:
                if _checksum(arrays, t_done, attrs["fingerprint"]) != attrs["sha256"]:
                    raise _refuse(path, "is damaged or was written by a different configuration (its "
                                  "fingerprint differs and its SHA-256 checksum does not match its "
                                  f"contents); {_AFRESH}")
                raise _refuse(path, "was written by a different configuration; remove it or run with "
                              "the configuration that wrote it")
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
        if isinstance(e, ParameterError):
            raise
        what = "; ".join(str(e).split("\n")) or type(e).__name__
        raise _refuse(path, f"cannot be read as a checkpoint ({what}): it is damaged or not a "
                      f"checkpoint; {_AFRESH}") from None
    if _checksum(arrays, t_done, fingerprint) != attrs["sha256"]:
        raise _refuse(path, f"is damaged (its SHA-256 checksum does not match its contents); {_AFRESH}")
    return t_done, arrays


def _load_checkpoint(path, fingerprint, template, width: int = 4):
    """``(states, t_done, census, snapshots)`` from a checkpoint; ``template``: a pytree of the
    kernel's state (e.g. from ``jax.eval_shape``) whose structure the stored leaves fill;
    ``width``: the census row's (4, or 8 on a colonizable disk: the GHZ's, the outer region's).

    Refuses (:class:`~ghz_jax.model.ParameterError`, kind ``"Checkpoint"``) a file that is not
    a readable checkpoint, was written by another configuration, fails its checksum, or whose
    arrays do not have the shapes of this run."""
    t_done, arrays = _read_checkpoint(path, fingerprint)
    T = json.loads(fingerprint)["t_now"]
    if not 0 <= t_done <= T:
        raise _refuse(path, f"is inconsistent: t_done = {t_done} is outside [0, {T}]; {_AFRESH}")
    names, shapes = _leaf_names(template), jax.tree.leaves(template)
    lead = shapes[0].shape[:2]
    want = {n: (tuple(s.shape), np.dtype(s.dtype)) for n, s in zip(names, shapes)}
    want["census"] = (lead + (t_done + 1, width), np.dtype(np.int32))
    for name, (shape, dtype) in want.items():
        got = arrays.get(name)
        if got is None or got.shape != shape or got.dtype != dtype:
            found = "missing" if got is None else f"{got.dtype}{list(got.shape)}"
            raise _refuse(path, f"is inconsistent: {name} is {found}, this run needs "
                          f"{dtype}{list(shape)}; {_AFRESH}")
    states = jax.tree.unflatten(jax.tree.structure(template), [jnp.asarray(arrays[n]) for n in names])
    snaps: dict[int, dict[str, np.ndarray]] = {}
    for name, arr in arrays.items():
        if name.startswith("snapshots/"):
            _, epoch, field = name.split("/")
            snaps.setdefault(int(epoch), {})[field] = arr
    cen = np.zeros(lead + (T + 1, width), np.int32)
    cen[:, :, : t_done + 1] = arrays["census"]
    return states, t_done, cen, dict(sorted(snaps.items()))


def _check_state(path, lattice, t_done: int, cen, snaps, geometry, epochs) -> None:
    """Refuse a loaded checkpoint whose state breaks the model's invariants: lattice values
    0..3 on active cells and INERT elsewhere (state and snapshots), census rows ``t ≤ t_done``
    summing to ``V0`` (and on a colonizable disk the outer region's to ``V_outer``) and the
    last equal to the lattice's counts, one snapshot per epoch ``≤ t_done``. The last check of
    a resume: a checkpoint that passes it is accepted, and the :func:`resume_notice` callback,
    if any, is told so."""
    active = geometry.active
    regions = [("V0", geometry.V0, geometry.ghz)]
    if geometry.beyond_ghz:
        regions.append(("V_outer", geometry.V_outer, geometry.outer))

    def bad_lattice(lat) -> bool:
        lat = np.asarray(lat)
        return bool(np.any(np.where(active, lat > 3, lat != INERT)))

    if bad_lattice(lattice):
        raise _refuse(path, f"is inconsistent: its lattice has values outside 0..3 on active cells "
                      f"or not INERT ({INERT}) outside the annulus; {_AFRESH}")
    lat = np.asarray(lattice)
    for r, (name, V, mask) in enumerate(regions):
        rows = cen[:, :, : t_done + 1, 4 * r: 4 * r + 4]
        if np.any(rows < 0) or np.any(rows.sum(-1) != V):
            raise _refuse(path, f"is inconsistent: its census rows do not each sum to {name} = {V}; {_AFRESH}")
        cells = tuple(range(-len(geometry.shape), 0))  # the box's axes, 3 on a slab
        counts = np.stack([((lat == s) & mask).sum(cells) for s in range(4)], -1)
        if not np.array_equal(counts, rows[:, :, t_done]):
            raise _refuse(path, f"is inconsistent: its census at t = {t_done} is not the lattice's counts; {_AFRESH}")
    due = {e for e in epochs if e <= t_done}
    if set(snaps) != due or any(bad_lattice(d.get("lattice", -1)) or "tc_age" not in d for d in snaps.values()):
        raise _refuse(path, f"is inconsistent: its snapshots are not those of the epochs up to "
                      f"t = {t_done}, or hold impossible lattice values; {_AFRESH}")
    notice = _RESUME_NOTICE.get()
    if notice is not None:
        notice(path, t_done)
