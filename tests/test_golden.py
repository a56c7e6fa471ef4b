"""Golden hashes: results must stay bitwise identical through refactors.

Each case runs a fixed configuration through the public API and hashes what it produces (the
census, the snapshots' lattices and TC ages, a relaxed rollout's census and final lattice).
The hashes were recorded before the package was reorganised into layers; a change to any of
them means a refactor changed a result, which must never happen silently. A deliberate change
of the model's random-number schedule or rules updates them in the same commit, with the reason.

Run ``python tests/test_golden.py`` to print the current hashes."""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ghz_jax as gj

GOLDEN = {
    "quick_preset": "33448eb4af47b03a1a73a618f3d30b0a",
    "exact_small": "d1752e9c5effef99c488f49fe4fd7d5c",
    "clock_small": "09a41433c8eecd7d52658dcd2c0ba292",
    "clock_general_forcing": "399d8f6e8cd9bc18007bd8d90555e14d",
    "exact_run_spread": "ee555954e96f7165e9f90ac49925a34d",
    "clock_run_spread": "9bfe6fd4d61c451938d4450d08502a83",
    "clock_none_linear": "2fea8ea0ea5b363ad9e3d024811af739",
    "relaxed_st": "1e27dc8e380ffac4315cb95e0417515f",
    "relaxed_soft": "775cff1d6d117673dddb965c29439a6d",
}


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def ensemble_digest(ens) -> str:
    parts = [ens.census]
    for epoch in sorted(ens.snapshots):
        parts += [ens.snapshots[epoch]["lattice"], ens.snapshots[epoch]["tc_age"]]
    return digest(*parts)


def _small_tensor(**extra):
    return gj.TransitionTensor.from_timescales(
        {"P_010": (8.0, 4.0), "P_120": (8.0, 4.0), "P_230": (6.0, 3.0), "P_134": (4.0, 1.0),
         "P_234": (4.0, 1.0), "P_310": (25.0, 5.0), **extra},
        unit="Myr",
    )


_RESETS = gj.Resets(sn_rate=2e-3, grb_rate=2e-3, grb_radius_kpc=0.7)


def _small(kernel: str, tensor, weights=gj.Weights()) -> str:
    galaxy = gj.Galaxy(gj.Geometry(cells_per_kpc=3), t_now=63, weights=weights)
    spec = gj.RunSpec(runs=3, seed=11, chunk_steps=21, snapshot_epochs=(0, 21, 63), kernel=kernel)
    return ensemble_digest(gj.simulate(galaxy, tensor, _RESETS, spec, progress=False))


def _relaxed(mode: str) -> str:
    galaxy = gj.Galaxy(gj.Geometry(cells_per_kpc=2), t_now=40)
    tensor = _small_tensor()
    model = gj.make_relaxed_model(galaxy, _RESETS, tensor, mode=mode)
    key = jax.random.fold_in(jax.random.PRNGKey(5), 0)

    def history(k):
        def body(s, t):
            s = model.step_fn(s, t, k, tensor)
            return s, model.census_fn(s)

        return jax.lax.scan(body, model.init_fn(k, tensor), jnp.arange(40))

    state, cen = jax.jit(history)(key)
    return digest(cen, state.cell.lattice, state.x)


def case(name: str) -> str:
    if name == "quick_preset":
        r = gj.resolve(gj.default_config("quick"))
        return ensemble_digest(gj.simulate(r.galaxy, r.tensor, r.resets, r.spec, progress=False))
    if name == "exact_small":
        return _small("exact", _small_tensor())
    if name == "clock_small":
        return _small("clock", _small_tensor())
    if name == "clock_general_forcing":  # two forced slots per state: the dense forced path
        # P_012 is weighted by the stellar density by default (docs/model.md §15); the hash
        # was recorded before weights existed, and a weight of 1 must keep it bit for bit.
        return _small("clock", _small_tensor(P_012=(30.0, 5.0), P_034=(6.0, 1.0)),
                      gj.Weights({"P_012": 1.0}))
    if name in ("exact_run_spread", "clock_run_spread"):
        t = gj.TransitionTensor.from_dict({**_small_tensor().to_dict(), "spread": "run"})
        return _small(name.split("_")[0], t)
    if name == "clock_none_linear":
        t = gj.TransitionTensor.from_dict({**_small_tensor().to_dict(), "spread": "none",
                                           "conversion": "linear"})
        return _small("clock", t)
    if name == "relaxed_st":
        return _relaxed("st")
    if name == "relaxed_soft":
        return _relaxed("soft")
    raise KeyError(name)


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden(name):
    assert case(name) == GOLDEN[name], f"{name}: results changed (see this module's docstring)"


if __name__ == "__main__":
    for name in GOLDEN:
        print(f'    "{name}": "{case(name)}",', flush=True)
