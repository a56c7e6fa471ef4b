"""Checkpoints of a running ensemble (docs/model.md §12.1).

The state after a chunk, written atomically and matched against the configuration on resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from ..model import ParameterError, Problem



# ----------------------------------------------------------------------------- checkpoints
def _fingerprint(galaxy, tensor, resets, spec, config) -> str:
    """A string that changes whenever anything that determines the result changes."""

    t = jax.tree.map(lambda x: np.asarray(x).tolist(), tensor)
    return json.dumps(
        {
            "galaxy": repr(galaxy.geometry), "t_now": galaxy.t_now,
            "sfr": galaxy.sfr.value.tolist(), "amr": galaxy.amr.value.tolist(),
            "habitability": repr(galaxy.habitability), "resets": repr(resets),
            "tensor": [t.elements, t.tau_myr, t.dtau_myr, t.reset, t.spread, t.conversion],
            "runs": spec.runs, "seed": spec.seed, "first_run": spec.first_run, "kernel": spec.kernel.result_key(),
            "epochs": spec.snapshot_epochs, "config": config,
        },
        sort_keys=True,
        default=str,
    )


def _leaf_names(tree) -> list[str]:
    """``state/<field>[/<field>…]`` dataset name of every leaf of a state pytree."""
    paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    return ["state/" + "/".join(str(getattr(k, "name", k)) for k in path) for path, _ in paths]


def _save_checkpoint(path, fingerprint, states, t_done, cen, snaps):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["fingerprint"] = fingerprint
        f.attrs["t_done"] = t_done
        for name, leaf in zip(_leaf_names(states), jax.tree.leaves(states)):
            f.create_dataset(name, data=np.asarray(leaf), compression="lzf")
        f.create_dataset("census", data=cen[:, :, : t_done + 1], compression="lzf")
        for epoch, d in snaps.items():
            for name, arr in d.items():
                f.create_dataset(f"snapshots/{epoch}/{name}", data=arr, compression="lzf")
    os.replace(tmp, path)


def _load_checkpoint(path, fingerprint, template):
    """``(states, t_done, census, snapshots)`` from a checkpoint; ``template``: a pytree of the
    kernel's state (e.g. from ``jax.eval_shape``) whose structure the stored leaves fill."""
    with h5py.File(path, "r") as f:
        if f.attrs["fingerprint"] != fingerprint:
            raise ParameterError("Checkpoint", [Problem(
                "checkpoint", "was written by a different configuration; remove it or run with "
                "the configuration that wrote it", source=str(path), show_value=False)])
        t_done = int(f.attrs["t_done"])
        leaves = [jnp.asarray(f[name][...]) for name in _leaf_names(template)]
        states = jax.tree.unflatten(jax.tree.structure(template), leaves)
        part = f["census"][...]
        snaps = {
            int(e): {k: g[k][...] for k in g} for e, g in f.get("snapshots", {}).items()
        }

    T = json.loads(fingerprint)["t_now"]
    cen = np.zeros(part.shape[:2] + (T + 1, 4), np.int32)
    cen[:, :, : t_done + 1] = part
    return states, t_done, cen, snaps
