"""The 1-D Fermi boundary (docs/model.md §13): the θ where the ensemble mean ``V/V0(t_now)``
equals a threshold, by ``optimistix.Newton`` (relaxed kernel, forward-mode derivatives) and
``optimistix.Bisection`` (any kernel), over independent seed batches."""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..kernels import (
    DEFAULT_TEMPERATURE,
    Kernel,
)
from ..model import (
    Galaxy,
    Resets,
)
from ._history import history_fn, keys_for, quiet_until
from ._params import ParameterSpace
from ._safeguarded import SafeguardedNewton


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


@functools.cache  # the same f gives the same wrapped function, so optimistix compiles once
def _forward_derivative(f: Callable) -> Callable:
    """``f((1,), args)`` whose derivative is one ``jax.jvp`` taken as a value: optimistix
    linearizes its function, and ``jax.linearize`` of a long scan keeps every step's
    residuals (≈ 100 GB for 10⁴ steps at R = 10), whereas this keeps one number."""

    @jax.custom_jvp
    def g(theta, args):
        return f(theta, args)

    @g.defjvp
    def g_jvp(primals, tangents):
        theta, args = primals
        y, dy = jax.jvp(lambda th: f(th, args), (theta,), (jnp.ones_like(theta),))
        return y, dy * tangents[0][0]

    return g


def boundary_newton(f: Callable, threshold: float, theta0: float, *, lower: float, upper: float,
                    args=None, ytol: float = 1e-3, ftol: float = 1e-2, max_steps: int = 20,
                    safeguard: bool = False) -> Root:
    """θ with ``f(θ, args) = threshold`` by ``optimistix.Newton``. ``f``: ``((1,), args) →
    ()``, differentiable in θ; its derivative is one ``jax.jvp`` per step (forward mode: no
    memory growing with the horizon). Stops when the θ step is below ``ytol`` (dex) and
    ``|f/threshold − 1| < ftol``; iterates are clipped to ``[lower, upper]``. With common
    random numbers ``f`` is a fine, rough staircase, so ``ftol`` must exceed its roughness.
    Pass data that changes between calls (run keys) in ``args``, not in a closure, so the
    solver compiles once.

    ``safeguard=True`` uses :class:`SafeguardedNewton` instead: Newton steps inside the
    bracket that the signs of ``f − threshold`` establish on ``[lower, upper]`` (two more
    forward evaluations, at the ends), bisection where a step would leave it; it also stops
    once the bracket is below ``ytol``. For objectives whose derivative estimate can be too
    shallow (experiments/fermi_atlas.md §3)."""
    if safeguard:
        sol = optx.root_find(
            _RelativeResidual(_forward_derivative(f), float(threshold), ytol, ftol, True),
            SafeguardedNewton(rtol=0.0, atol=ytol), jnp.asarray(theta0, jnp.float32), args,
            options={"lower": lower, "upper": upper}, max_steps=max_steps, throw=False)
        return _root(sol, sol.value)
    sol = optx.root_find(
        _RelativeResidual(_forward_derivative(f), float(threshold), ytol, ftol, False),
        optx.Newton(rtol=0.0, atol=ytol),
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
                             ftol: float = 1e-2, newton_kernel: Kernel | str = "relaxed",
                             bisection_kernel: Kernel | str = "exact") -> BoundaryResult:
    """The 1-D boundary of ``space`` (one free parameter) by Newton on a differentiable model
    (``newton_kernel``, default the relaxed kernel at ``temperature``) and by bisection on a
    forward-only one (``bisection_kernel``: ``"exact"``, or the fast
    :class:`~ghz_jax.kernels.ClockKernel`), both with the same ``runs`` run keys of each seed
    (common random numbers); the spread over seeds is the Monte Carlo uncertainty."""
    if space.dim != 1:
        raise ValueError(f"space has {space.dim} parameters; the boundary needs exactly 1")
    V0 = galaxy.geometry.V0
    f_relaxed = _v_now_fn(galaxy, resets, space, newton_kernel, temperature, V0)
    f_exact = _v_now_fn(galaxy, resets, space, bisection_kernel, temperature, V0)

    tol = {"ytol": ytol, "ftol": ftol}
    newton, bisection = [], []
    for seed in seeds:
        keys = keys_for(seed, runs)
        newton.append(boundary_newton(f_relaxed, threshold, theta0, lower=lower, upper=upper,
                                      args=keys, **tol))
        bisection.append(boundary_bisection(f_exact, threshold, lower=lower, upper=upper,
                                            args=keys, **tol))
    return BoundaryResult(newton, bisection, tuple(seeds))


# ----------------------------------------------------------------------------- through an atlas
@dataclass
class BoundaryTrace:
    """The boundary ``⟨V/V0⟩(t_now) = threshold`` traced across a 2-D space (θ in log10 yr).

    ``along``: ``(m,)`` values of the second parameter; ``newton``, ``bisection``: ``(m,)``
    roots in the first (NaN where the box holds no crossing or the solver did not converge);
    ``newton_roots``, ``bisection_roots``: the :class:`Root` tuples (with the last iterate
    and the step count of a solver that did not converge); ``wall_s``: ``(m, 2)`` seconds of
    each."""

    along: np.ndarray
    newton_roots: list[Root | None]
    bisection_roots: list[Root | None]
    wall_s: np.ndarray

    @staticmethod
    def _theta(roots):
        return np.array([np.nan if r is None or not r.ok else r.theta for r in roots])

    @property
    def newton(self) -> np.ndarray:
        return self._theta(self.newton_roots)

    @property
    def bisection(self) -> np.ndarray:
        return self._theta(self.bisection_roots)


def slice_space(space: ParameterSpace, value: float) -> ParameterSpace:
    """The 1-D space of the first parameter of a 2-D ``space`` with the second fixed at
    ``value`` (log10 yr)."""
    if space.dim != 2:
        raise ValueError(f"space has {space.dim} parameters; tracing a boundary needs 2")
    base = space.to_tensor(np.array([float(space.lower[0]), value]))
    return ParameterSpace(base, [space.free[0]], space.lower[0], space.upper[0], dtau=space.dtau)


def trace_boundary(galaxy: Galaxy, resets: Resets, space: ParameterSpace, along, *, threshold: float,
                   keys, theta0=None, temperature: float = DEFAULT_TEMPERATURE,
                   newton_kernel: Kernel | str = "relaxed", bisection_kernel: Kernel | str = "clock",
                   ytol: float = 1e-2, ftol: float = 5e-2, newton: bool = True,
                   safeguard: bool = False, warm_start: float | None = None) -> BoundaryTrace:
    """For each second-parameter value of ``along``, the first parameter's root of
    ``⟨V/V0⟩(t_now) = threshold``: ``optimistix.Newton`` on ``newton_kernel`` (differentiable;
    started at ``theta0[i]``, e.g. the crossing interpolated in an atlas) and
    ``optimistix.Bisection`` on ``bisection_kernel``, with the same run ``keys``.

    A value whose box ends do not bracket the threshold (by the bisection model) has no
    crossing: NaN roots, no solver run. ``safeguard``: Newton inside the bracket
    (:class:`SafeguardedNewton`, see :func:`boundary_newton`). ``warm_start``: if given, the
    ``tc_fraction`` of :func:`quiet_until`: Newton's tangents start at the last epoch where no
    run of ``keys`` holds more TCs than that fraction of V0 (0: none, the full history's
    derivative), found by one forward pass at Newton's start for each value of ``along`` (its
    time counts in Newton's); colonization and TC-lifetime parameters only."""
    along = np.asarray(along, np.float64)
    theta0 = np.full(along.shape, np.nan) if theta0 is None else np.asarray(theta0, np.float64)
    V0, lo, hi = galaxy.geometry.V0, float(space.lower[0]), float(space.upper[0])
    newton_roots, bisection_roots, wall = [], [], np.zeros((along.size, 2))
    for i, value in enumerate(along):
        sub = slice_space(space, value)
        fn = {"bisection": _v_now_fn(galaxy, resets, sub, bisection_kernel, temperature, V0)}
        t0 = time.perf_counter()
        ends = [float(fn["bisection"](jnp.asarray([x], jnp.float32), keys)) for x in (lo, hi)]
        if (ends[0] - threshold) * (ends[1] - threshold) > 0:
            newton_roots.append(None)
            bisection_roots.append(None)
            continue
        tol = {"ytol": ytol, "ftol": ftol}
        bisection_roots.append(boundary_bisection(fn["bisection"], threshold, lower=lo, upper=hi,
                                                  args=keys, **tol))
        wall[i, 1] = time.perf_counter() - t0
        t0 = time.perf_counter()
        start = theta0[i] if np.isfinite(theta0[i]) else 0.5 * (lo + hi)
        grad_from = (quiet_until(galaxy, resets, sub, keys, kernel=newton_kernel, temperature=temperature,
                                 tc_fraction=warm_start, theta=[start])
                     if warm_start is not None and newton else None)
        fn["newton"] = _v_now_fn(galaxy, resets, sub, newton_kernel, temperature, V0, grad_from)
        newton_roots.append(boundary_newton(fn["newton"], threshold, start, lower=lo, upper=hi,
                                            args=keys, safeguard=safeguard, **tol)
                            if newton else None)
        wall[i, 0] = time.perf_counter() - t0
    return BoundaryTrace(along, newton_roots, bisection_roots, wall)


def _v_now_fn(galaxy, resets, space, kernel, temperature, V0, grad_from=None):
    hist = history_fn(galaxy, resets, space, kernel=kernel, temperature=temperature,
                      grad_from=grad_from)

    def f(theta, keys):
        return jnp.mean(hist(theta, keys)[1][:, -1, 3]) / V0

    return f
