"""Checkpoints of a running ensemble (docs/model.md §12.1).

The state after a chunk, written atomically and durably (``fsync`` of the file, then of its
directory), and proved on resume: the file carries a SHA-256 over every stored array (name,
dtype, shape and bytes), ``t_done`` and the configuration's fingerprint, and the state it holds
must satisfy the model's invariants (lattice values, census rows, ``t_done``). A checkpoint
that fails any check is refused with a :class:`~ghz_jax.model.ParameterError`, never resumed."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from ..model import INERT, ParameterError, Problem

#: The ``format`` attribute of a checkpoint file.
FORMAT = "ghz_jax-checkpoint-2"
#: Configuration keys that cannot change a result (docs/model.md §12.1): a run may resume
#: under other values of them.
_NOT_RESULT = {"run": ("chunk_steps", "batching", "memory_limit_gb"), "output": None}
_AFRESH = "remove the file to start afresh"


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


def _fingerprint(galaxy, tensor, resets, spec, config) -> str:
    """A string that changes whenever anything that determines the result changes, and only
    then: not with ``run.chunk_steps`` or ``run.batching`` (the results do not depend on them)."""

    t = jax.tree.map(lambda x: np.asarray(x).tolist(), tensor)
    return json.dumps(
        {
            "galaxy": repr(galaxy.geometry), "t_now": galaxy.t_now,
            "sfr": galaxy.sfr.value.tolist(), "amr": galaxy.amr.value.tolist(),
            "habitability": repr(galaxy.habitability), "resets": repr(resets),
            "tensor": [t.elements, t.tau_myr, t.dtau_myr, t.reset, t.spread, t.conversion],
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
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    arrays = {name: np.asarray(leaf) for name, leaf in zip(_leaf_names(states), jax.tree.leaves(states))}
    arrays["census"] = np.asarray(cen[:, :, : t_done + 1])
    for epoch, d in snaps.items():
        for name, arr in d.items():
            arrays[f"snapshots/{epoch}/{name}"] = np.asarray(arr)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["fingerprint"] = fingerprint
            f.attrs["t_done"] = t_done
            f.attrs["sha256"] = _checksum(arrays, t_done, fingerprint)
            for name, arr in arrays.items():
                f.create_dataset(name, data=arr, compression="lzf")
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path)


def _read_all(f: h5py.File) -> dict[str, np.ndarray]:
    """Every dataset of an open file, by its full name."""
    arrays = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            arrays[name] = obj[...]

    f.visititems(visit)
    return arrays


def _read_checkpoint(path, fingerprint):
    """``(t_done, arrays)`` of a checkpoint whose format, configuration and checksum hold."""
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: f.attrs.get(k) for k in ("format", "fingerprint", "t_done", "sha256")}
            if not (isinstance(attrs["format"], str) and attrs["format"] == FORMAT
                    and isinstance(attrs["fingerprint"], str) and isinstance(attrs["sha256"], str)):
                raise _refuse(path, f"is not a ghz_jax checkpoint (no {FORMAT!r} format attribute, "
                              f"perhaps a results file or an older checkpoint); {_AFRESH}")
            if attrs["fingerprint"] != fingerprint:
                raise _refuse(path, "was written by a different configuration; remove it or run with "
                              "the configuration that wrote it")
            arrays, t_done = _read_all(f), int(attrs["t_done"])
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
        if isinstance(e, ParameterError):
            raise
        what = "; ".join(str(e).split("\n")) or type(e).__name__
        raise _refuse(path, f"cannot be read as a checkpoint ({what}): it is damaged or not a "
                      f"checkpoint; {_AFRESH}") from None
    if _checksum(arrays, t_done, fingerprint) != attrs["sha256"]:
        raise _refuse(path, f"is damaged (its SHA-256 checksum does not match its contents); {_AFRESH}")
    return t_done, arrays


def _load_checkpoint(path, fingerprint, template):
    """``(states, t_done, census, snapshots)`` from a checkpoint; ``template``: a pytree of the
    kernel's state (e.g. from ``jax.eval_shape``) whose structure the stored leaves fill.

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
    want["census"] = (lead + (t_done + 1, 4), np.dtype(np.int32))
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
    cen = np.zeros(lead + (T + 1, 4), np.int32)
    cen[:, :, : t_done + 1] = arrays["census"]
    return states, t_done, cen, dict(sorted(snaps.items()))


def _check_state(path, lattice, t_done: int, cen, snaps, active, V0: int, epochs) -> None:
    """Refuse a loaded checkpoint whose state breaks the model's invariants: lattice values
    0..3 on active cells and INERT elsewhere (state and snapshots), census rows ``t ≤ t_done``
    summing to ``V0`` and the last equal to the lattice's counts, one snapshot per epoch
    ``≤ t_done``."""
    active = np.asarray(active, bool)

    def bad_lattice(lat) -> bool:
        lat = np.asarray(lat)
        return bool(np.any(np.where(active, lat > 3, lat != INERT)))

    if bad_lattice(lattice):
        raise _refuse(path, f"is inconsistent: its lattice has values outside 0..3 on active cells "
                      f"or not INERT ({INERT}) outside the annulus; {_AFRESH}")
    rows = cen[:, :, : t_done + 1]
    if np.any(rows < 0) or np.any(rows.sum(-1) != V0):
        raise _refuse(path, f"is inconsistent: its census rows do not each sum to V0 = {V0}; {_AFRESH}")
    lat = np.asarray(lattice)
    counts = np.stack([(lat == s).sum((-2, -1)) for s in range(4)], -1)
    if not np.array_equal(counts, rows[:, :, t_done]):
        raise _refuse(path, f"is inconsistent: its census at t = {t_done} is not the lattice's counts; {_AFRESH}")
    due = {e for e in epochs if e <= t_done}
    if set(snaps) != due or any(bad_lattice(d.get("lattice", -1)) or "tc_age" not in d for d in snaps.values()):
        raise _refuse(path, f"is inconsistent: its snapshots are not those of the epochs up to "
                      f"t = {t_done}, or hold impossible lattice values; {_AFRESH}")
