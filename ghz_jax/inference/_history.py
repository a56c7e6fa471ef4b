"""Ensemble histories as functions of θ with common random numbers (docs/model.md §13): θ ↦
the histories of a fixed set of runs, with any kernel as the forward model."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from ..ensemble import RunSpec, run_keys
from ..kernels import (
    DEFAULT_TEMPERATURE,
    Kernel,
    RelaxedKernel,
    as_kernel,
    rollout,
)
from ..model import (
    Galaxy,
    Resets,
)
from ._params import ParameterSpace


def keys_for(seed: int, runs: int, first_run: int = 0) -> jax.Array:
    """``(runs, 2)`` run keys, as :func:`ghz_jax.simulate` would use them."""
    return run_keys(RunSpec(runs=runs, seed=seed, first_run=first_run))


# ----------------------------------------------------------------------------- ensembles
def history_fn(galaxy: Galaxy, resets: Resets, space: ParameterSpace, *,
               kernel: Kernel | str = "relaxed", mode: str = "st",
               temperature: float = DEFAULT_TEMPERATURE, chunk: int | None = None,
               batching: str = "auto") -> Callable:
    """``f(theta (d,), keys (R, 2), temperature=None) → (final states, census
    (R, t_now + 1, 4) float32)``: the histories of the runs of ``keys`` at θ.

    Args:
        galaxy, resets, space: the setting and the parameter space of θ.
        kernel: the forward model, any :class:`~ghz_jax.kernels.Kernel` or its name. With
            :class:`~ghz_jax.kernels.RelaxedKernel` ``f`` is differentiable in θ; the name
            ``"relaxed"`` means ``RelaxedKernel(mode, temperature)``. The clock kernel is the
            fast choice for forward-only work; the exact kernel is the reference.
        mode, temperature: the relaxed kernel's options when ``kernel`` is a name.
        chunk: steps per ``jax.checkpoint`` chunk for reverse mode (see
            :func:`~ghz_jax.kernels.rollout`).
        batching: how the runs of ``keys`` are advanced: ``"vmap"`` (one vectorised
            program), ``"map"`` (one after another, so each run costs what it needs: the
            clock kernel's event loops under ``vmap`` run to the busiest run's trip count)
            or ``"auto"`` (default: ``"vmap"`` for the relaxed kernel, whose step is dense,
            ``"map"`` otherwise). The results are the same either way.

    Returns:
        ``f``; its ``temperature``, if given, replaces a relaxed kernel's (it may be traced)
        and is ignored by the other kernels."""
    if kernel == "relaxed":
        kernel = RelaxedKernel(mode, temperature)
    kernel = as_kernel(kernel)

    def one(theta, key, temp):
        k = kernel
        if temp is not None and isinstance(k, RelaxedKernel):
            k = RelaxedKernel(k.mode, temp, k.fused)
        model = k.model(galaxy, resets, space.base)
        return rollout(model, space.to_tensor(theta), key, galaxy.t_now, chunk=chunk)

    if batching == "auto":
        batching = "vmap" if isinstance(kernel, RelaxedKernel) else "map"
    if batching not in ("vmap", "map"):
        raise ValueError(f"batching = {batching!r}: allowed 'auto', 'vmap', 'map'")

    def f(theta, keys, temperature=None):
        if batching == "vmap":
            return jax.vmap(one, (None, 0, None))(theta, keys, temperature)
        return jax.lax.map(lambda key: one(theta, key, temperature), keys)

    return f


def mean_v_over_v0_fn(galaxy: Galaxy, resets: Resets, space: ParameterSpace, keys, **kwargs):
    """``f(theta (d,)) → ()``: ensemble mean ``V/V0(t_now)`` over the runs of ``keys``
    (``kwargs`` as :func:`history_fn`)."""
    hist = history_fn(galaxy, resets, space, **kwargs)
    V0 = galaxy.geometry.V0

    def f(theta):
        _, cen = hist(theta, keys)
        return jnp.mean(cen[:, -1, 3]) / V0

    return f


