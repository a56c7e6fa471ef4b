"""The 1-D Fermi boundary (docs/model.md §13): the θ where the ensemble mean ``V/V0(t_now)``
equals a threshold, by ``optimistix.Newton`` (relaxed kernel, forward-mode derivatives) and
``optimistix.Bisection`` (any kernel), over independent seed batches."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..kernels import (
    DEFAULT_TEMPERATURE,
)
from ..model import (
    Galaxy,
    Resets,
)
from ._history import history_fn, keys_for
from ._params import ParameterSpace


# ----------------------------------------------------------------------------- 1-D boundary
class Root(NamedTuple):
    """A root-finder result: ``theta`` (log10 yr), ``steps`` taken, ``ok`` (converged)."""

    theta: float
    steps: int
    ok: bool


class _RelativeResidual(eqx.Module):
    """``(f/threshold − 1)·ytol/ftol`` as an optimistix ``fn(y, args)``: with a solver
    ``atol = ytol`` it stops on a θ step (or bracket) below ``ytol`` *and* a relative
    residual below ``ftol``. A module whose fields are all static, so two residuals of the
    same ``f`` and tolerances are equal and optimistix reuses its compiled solver for them
    (no cache of our own)."""

    f: Callable = eqx.field(static=True)
    threshold: float = eqx.field(static=True)
    ytol: float = eqx.field(static=True)
    ftol: float = eqx.field(static=True)
    scalar: bool = eqx.field(static=True)

    def __call__(self, y, args):
        r = jnp.atleast_1d(self.f(jnp.atleast_1d(y), args) / self.threshold - 1.0)
        r = r * (self.ytol / self.ftol)
        return r[0] if self.scalar else r


def _root(sol, value) -> Root:
    return Root(float(value), int(sol.stats["num_steps"]), bool(sol.result == optx.RESULTS.successful))


def boundary_newton(f: Callable, threshold: float, theta0: float, *, lower: float, upper: float,
                    args=None, ytol: float = 1e-3, ftol: float = 1e-2, max_steps: int = 20) -> Root:
    """θ with ``f(θ, args) = threshold`` by ``optimistix.Newton``. ``f``: ``((1,), args) →
    ()``, differentiable in θ; its derivative is taken by ``jax.linearize`` (forward mode: no
    memory growing with the horizon). Stops when the θ step is below ``ytol`` (dex) and
    ``|f/threshold − 1| < ftol``; iterates are clipped to ``[lower, upper]``. With common
    random numbers ``f`` is a fine, rough staircase, so ``ftol`` must exceed its roughness.
    Pass data that changes between calls (run keys) in ``args``, not in a closure, so the
    solver compiles once."""
    sol = optx.root_find(
        _RelativeResidual(f, float(threshold), ytol, ftol, False), optx.Newton(rtol=0.0, atol=ytol),
        jnp.atleast_1d(jnp.asarray(theta0, jnp.float32)), args,
        options={"lower": jnp.asarray([lower], jnp.float32), "upper": jnp.asarray([upper], jnp.float32)},
        max_steps=max_steps, throw=False,
    )
    return _root(sol, sol.value[0])


def boundary_bisection(f: Callable, threshold: float, *, lower: float, upper: float, args=None,
                       ytol: float = 1e-3, ftol: float = 1e-2, max_steps: int = 40) -> Root:
    """θ with ``f(θ, args) = threshold`` by ``optimistix.Bisection`` on ``[lower, upper]``
    (``f`` need not be differentiable; the root must be bracketed). Stops when the bracket
    is below ``ytol`` (dex) and ``|f/threshold − 1| < ftol``."""
    sol = optx.root_find(
        _RelativeResidual(f, float(threshold), ytol, ftol, True), optx.Bisection(rtol=0.0, atol=ytol),
        jnp.asarray(0.5 * (lower + upper), jnp.float32), args,
        options={"lower": lower, "upper": upper}, max_steps=max_steps, throw=False,
    )
    return _root(sol, sol.value)


@dataclass
class BoundaryResult:
    """Both boundaries over independent seed batches (θ in log10 yr).

    ``newton``, ``bisection``: ``(B,)`` roots, one per batch (``Root`` tuples in
    ``newton_roots``, ``bisection_roots``); ``seeds``; summaries ``mean ± sem`` (standard
    error over batches) of each and of their paired difference."""

    newton_roots: list[Root]
    bisection_roots: list[Root]
    seeds: tuple[int, ...]

    @property
    def newton(self) -> np.ndarray:
        return np.array([r.theta for r in self.newton_roots])

    @property
    def bisection(self) -> np.ndarray:
        return np.array([r.theta for r in self.bisection_roots])

    @staticmethod
    def _mean_sem(x):
        return float(np.mean(x)), float(np.std(x, ddof=1) / np.sqrt(len(x)))

    @property
    def newton_mean_sem(self):
        return self._mean_sem(self.newton)

    @property
    def bisection_mean_sem(self):
        return self._mean_sem(self.bisection)

    @property
    def difference_mean_sem(self):
        return self._mean_sem(self.newton - self.bisection)


def boundary_by_seed_batches(galaxy: Galaxy, resets: Resets, space: ParameterSpace, threshold: float,
                             *, seeds, runs: int, theta0: float, lower: float, upper: float,
                             temperature: float = DEFAULT_TEMPERATURE, ytol: float = 1e-3,
                             ftol: float = 1e-2) -> BoundaryResult:
    """The 1-D boundary of ``space`` (one free parameter) by Newton on the relaxed model and by
    bisection on the exact model, both with the same ``runs`` run keys of each seed (common
    random numbers); the spread over seeds is the Monte Carlo uncertainty."""
    if space.dim != 1:
        raise ValueError(f"space has {space.dim} parameters; the boundary needs exactly 1")
    V0 = galaxy.geometry.V0
    relaxed = history_fn(galaxy, resets, space, kernel="relaxed", temperature=temperature)
    exact = history_fn(galaxy, resets, space, kernel="exact")

    def f_relaxed(theta, keys):
        return jnp.mean(relaxed(theta, keys)[1][:, -1, 3]) / V0

    def f_exact(theta, keys):
        return jnp.mean(exact(theta, keys)[1][:, -1, 3]) / V0

    tol = {"ytol": ytol, "ftol": ftol}
    newton, bisection = [], []
    for seed in seeds:
        keys = keys_for(seed, runs)
        newton.append(boundary_newton(f_relaxed, threshold, theta0, lower=lower, upper=upper,
                                      args=keys, **tol))
        bisection.append(boundary_bisection(f_exact, threshold, lower=lower, upper=upper,
                                            args=keys, **tol))
    return BoundaryResult(newton, bisection, tuple(seeds))
