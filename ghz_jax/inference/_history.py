"""Ensemble histories as functions of θ with common random numbers (docs/model.md §13): θ ↦
the histories of a fixed set of runs, with any kernel as the forward model."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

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
               batching: str = "auto", grad_from: int | None = None) -> Callable:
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
        grad_from: relaxed kernel only: the warm start of :func:`~ghz_jax.kernels.rollout`
            (the steps before this epoch carry no derivatives; the values are unchanged). The
            derivative is the full history's when no run holds a TC before it and θ frees
            only elements that act through TCs (:func:`quiet_until` finds such an epoch).

    Returns:
        ``f``; its ``temperature``, if given, replaces a relaxed kernel's (it may be traced)
        and is ignored by the other kernels."""
    if kernel == "relaxed":
        kernel = RelaxedKernel(mode, temperature)
    kernel = as_kernel(kernel)
    if grad_from is not None and not (isinstance(kernel, RelaxedKernel) and galaxy.dt_myr == 1.0
                                      and 0 <= grad_from <= galaxy.t_now):
        raise ValueError(f"grad_from = {grad_from!r}: a warm start needs the relaxed kernel, steps "
                         f"of 1 Myr and an epoch in [0, t_now = {galaxy.t_now}]")

    def one(theta, key, temp):
        k = kernel
        if temp is not None and isinstance(k, RelaxedKernel):
            k = RelaxedKernel(k.mode, temp, k.fused)
        model = k.model(galaxy, resets, space.base)
        warm = {} if grad_from is None else {"grad_from": grad_from, "reattach": k.reattach}
        return rollout(model, space.to_tensor(theta), key, galaxy.t_now, chunk=chunk, **warm)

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


def _forced_by_tcs(element: str) -> bool:
    return element[4] == "4"  # P_ij4: forced by each TC neighbour (docs/model.md §2)


def acts_through_tcs(element: str) -> bool:
    """Whether ``P_ijk`` can change a history only once a TC exists: a channel out of σ = 3
    (``i = 3``) or forced by TC neighbours (``k = 4``; docs/model.md §2)."""
    return element[2] == "3" or _forced_by_tcs(element)


def _busiest_corner(space: ParameterSpace) -> np.ndarray:
    """``(d,)``: the corner of ``space``'s box with the most TCs: the lower bound of an axis
    that holds a channel forced by TCs (colonization), the upper bound of the others (TC
    lifetimes)."""
    forced = [any(map(_forced_by_tcs, group)) for group in space.free]
    return np.where(forced, np.asarray(space.lower), np.asarray(space.upper))


def quiet_epoch(census, V0: int, tc_fraction: float = 0.0) -> int:
    """The latest epoch ``g`` up to which no run of ``census`` (``(R, T + 1, 4)``) holds more
    than ``tc_fraction · V0`` TCs; ``T`` if none ever does."""
    busy = (np.asarray(census)[..., 3] > tc_fraction * V0).any(axis=0)
    return max(int(np.argmax(busy)) - 1, 0) if busy.any() else busy.size - 1


def quiet_until(galaxy: Galaxy, resets: Resets, space: ParameterSpace, keys, *,
                kernel: Kernel | str = "relaxed", temperature: float = DEFAULT_TEMPERATURE,
                tc_fraction: float = 0.0, theta=None) -> int:
    """The latest epoch up to which no run of ``keys`` holds more than ``tc_fraction · V0`` TCs
    (:func:`quiet_epoch`): a ``grad_from`` for :func:`history_fn` (docs/model.md §10.3).

    With ``tc_fraction = 0`` (default) no run holds a TC before it, so the warm start's
    derivative is the full history's at every θ: as every free element acts only through TCs
    (:func:`acts_through_tcs`, else ``ValueError``), the steps before the first TC are the
    same at every θ. A larger fraction starts later and omits the share of the few TCs
    before it (a bias, measured by ``benchmarks/newton_cost.py``); a Newton root is not moved
    by it, only the steps towards it. One forward pass at ``theta`` (default
    the box's corner with the most TCs: fastest colonization, longest lifetimes)."""
    passive = [e for group in space.free for e in group if not acts_through_tcs(e)]
    if passive:
        raise ValueError(f"space.free: {passive} act before the first TC; a warm start from the "
                         "first TC needs elements P_3jk or P_ij4 only")
    if not 0.0 <= tc_fraction < 1.0:
        raise ValueError(f"tc_fraction = {tc_fraction!r}: allowed [0, 1)")
    theta = _busiest_corner(space) if theta is None else theta
    hist = history_fn(galaxy, resets, space, kernel=kernel, temperature=temperature)
    census = jax.jit(hist)(jnp.asarray(theta, jnp.float32), keys)[1]
    return quiet_epoch(census, galaxy.geometry.V0, tc_fraction)
