"""Inference drivers: optimistix boundaries and fits, emcee posteriors (docs/model.md §13; constraints §7), and the
gradient checks of the relaxed step (§10.3; the exact joint chain of a tiny lattice, as in §9).

Everything here is a function of a :class:`~ghz_jax.inference.ParameterSpace` vector θ
(log10 τ / yr) and a fixed set of run keys, so every evaluation of an ensemble observable
uses the same random numbers (common random numbers across θ: a deterministic objective for
the solvers and for MCMC). Run keys are :func:`ghz_jax.ensemble.run_keys`'s.

* :func:`history_fn` — θ ↦ ensemble histories with the exact step (docs/model.md §3) or the relaxed
  one (:class:`ghz_jax.kernels.RelaxedKernel`); differentiable in θ for the latter.
* :func:`boundary_newton` / :func:`boundary_bisection` — the 1-D Fermi boundary: the θ where
  the ensemble mean ``V/V0(t_now)`` equals a threshold, by ``optimistix.Newton`` (relaxed model,
  forward-mode derivatives) and ``optimistix.Bisection`` (exact model);
  :func:`boundary_by_seed_batches` repeats both over independent seed batches for the Monte
  Carlo uncertainty.
* :func:`fit_census` — ``optimistix.least_squares`` (Levenberg–Marquardt or Gauss–Newton) of
  the log-timescales to a target census curve.
* :func:`make_log_prob`, :func:`run_emcee`, :func:`posterior_summary` — an emcee posterior
  under a Fermi constraint (:mod:`ghz_jax.analysis.constraints`) and the space's prior.
* :func:`joint_chain_census` — the exact expected census of a tiny lattice from its joint
  Markov chain (4^V0 states), for validating gradients.
* :func:`gradient_cost` — time and memory of one gradient through a long horizon.
"""

from __future__ import annotations

import functools
import itertools
import os
import resource
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import emcee
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..analysis import constraints
from ..ensemble import RunSpec, run_keys
from ..kernels import DEFAULT_TEMPERATURE, CellState, Kernel, RelaxedKernel, as_kernel, rollout, unit_hazards
from ..model import INERT, Galaxy, Resets, layout, perceive, slot_hazards, table_hazards, tc_age
from ._params import ParameterSpace

def keys_for(seed: int, runs: int, first_run: int = 0) -> jax.Array:
    """``(runs, 2)`` run keys, as :func:`ghz_jax.simulate` would use them."""
    return run_keys(RunSpec(runs=runs, seed=seed, first_run=first_run))


# ----------------------------------------------------------------------------- ensembles
def history_fn(galaxy: Galaxy, resets: Resets, space: ParameterSpace, *,
               kernel: Kernel | str = "relaxed", mode: str = "st",
               temperature: float = DEFAULT_TEMPERATURE, chunk: int | None = None) -> Callable:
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

    Returns:
        ``f``; its ``temperature``, if given, replaces a relaxed kernel's (it may be traced)
        and is ignored by the other kernels."""
    if kernel == "relaxed":
        kernel = RelaxedKernel(mode, temperature)
    kernel = as_kernel(kernel)

    def one(theta, key, temp):
        k = kernel
        if temp is not None and isinstance(k, RelaxedKernel):
            k = RelaxedKernel(k.mode, temp)
        model = k.model(galaxy, resets, space.base)
        return rollout(model, space.to_tensor(theta), key, galaxy.t_now, chunk=chunk)

    def f(theta, keys, temperature=None):
        return jax.vmap(one, (None, 0, None))(theta, keys, temperature)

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


# ----------------------------------------------------------------------------- 1-D boundary
class Root(NamedTuple):
    """A root-finder result: ``theta`` (log10 yr), ``steps`` taken, ``ok`` (converged)."""

    theta: float
    steps: int
    ok: bool


@functools.lru_cache(maxsize=64)
def _relative_residual(f, threshold, ytol, ftol, scalar):
    """``(f/threshold − 1)·ytol/ftol`` as an optimistix ``fn(y, args)``: with a solver
    ``atol = ytol`` it stops on a θ step (or bracket) below ``ytol`` *and* a relative
    residual below ``ftol``. Cached, so repeated solves with the same ``f`` (and new
    ``args``) reuse the compiled solver."""
    def fn(y, args):
        r = jnp.atleast_1d(f(jnp.atleast_1d(y), args) / threshold - 1.0) * (ytol / ftol)
        return r[0] if scalar else r

    return fn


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
        _relative_residual(f, float(threshold), ytol, ftol, False), optx.Newton(rtol=0.0, atol=ytol),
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
        _relative_residual(f, float(threshold), ytol, ftol, True), optx.Bisection(rtol=0.0, atol=ytol),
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


# ----------------------------------------------------------------------------- census fit
def census_curve(census, V0: int, epochs) -> jax.Array:
    """``(len(epochs), 3)`` ensemble-mean shares ``M_σ/V0`` of σ = 1, 2, 3 at ``epochs`` from
    a census ``(R, t_now + 1, 4)``."""
    return jnp.mean(census[:, jnp.asarray(epochs), 1:], axis=0) / V0


def fit_census(galaxy: Galaxy, resets: Resets, space: ParameterSpace, target, epochs, *, keys,
               theta0, solver: str = "lm", temperature: float = DEFAULT_TEMPERATURE,
               rtol: float = 1e-3, atol: float = 1e-4, max_steps: int = 40):
    """Least-squares fit of θ to a target census curve ``target`` ``(len(epochs), 3)`` (shares
    of σ = 1, 2, 3, as :func:`census_curve`) with the relaxed model on ``keys``, by
    ``optimistix.least_squares`` with ``LevenbergMarquardt`` (``solver="lm"``) or
    ``GaussNewton`` (``"gn"``); the Jacobian is forward mode. Returns the optimistix
    ``Solution`` (``.value`` the fitted θ)."""
    hist = history_fn(galaxy, resets, space, kernel="relaxed", temperature=temperature)
    V0 = galaxy.geometry.V0
    target = jnp.asarray(target, jnp.float32)

    def residuals(theta, _):
        return (census_curve(hist(theta, keys)[1], V0, epochs) - target).ravel()

    solvers = {"lm": optx.LevenbergMarquardt, "gn": optx.GaussNewton}
    if solver not in solvers:
        raise ValueError(f"solver={solver!r}: allowed {tuple(solvers)}")
    return optx.least_squares(
        residuals, solvers[solver](rtol=rtol, atol=atol), jnp.asarray(theta0, jnp.float32),
        options={"jac": "fwd"}, max_steps=max_steps, throw=False,
    )


# ----------------------------------------------------------------------------- emcee
@dataclass(frozen=True)
class FermiConstraint:
    """The constraint of an emcee posterior (docs/model.md §7), per run the product of:

    * global ``V/V0(t_now) < threshold``: hard if ``eps is None``, else
      ``sigmoid((threshold − V/V0)/eps)``;
    * local silence (if ``local``): the fraction of solar-ring cells with no TC of age
      ``≥ min_age_myr`` within ``radius_kpc`` at ``t_now`` (hard; exact model)."""

    threshold: float = 0.1
    eps: float | None = 0.02
    local: bool = False
    min_age_myr: float = 1.0
    radius_kpc: float = 0.1
    r_sun_kpc: float = constraints.R_SUN_KPC

    def per_run(self, states: CellState, census, galaxy: Galaxy) -> jax.Array:
        """``(R,)`` probability that each run satisfies the constraint."""
        v = census[:, -1, 3] / galaxy.geometry.V0
        if self.eps is None:
            p = constraints.global_hard(v, self.threshold)
        else:
            p = constraints.global_soft(v, self.threshold, self.eps)
        if self.local:
            ages = jax.vmap(tc_age, (0, None))(states, galaxy.t_now)
            silence = jax.vmap(lambda lat, age: constraints.local_silence_hard(
                lat, age, galaxy.geometry, min_age_myr=self.min_age_myr,
                radius_kpc=self.radius_kpc, r_sun_kpc=self.r_sun_kpc))(states.lattice, ages)
            p = p * silence
        return p


def make_log_prob(galaxy: Galaxy, resets: Resets, space: ParameterSpace, constraint: FermiConstraint,
                  *, keys) -> Callable[[np.ndarray], np.ndarray]:
    """An emcee ``log_prob`` for ``vectorize=True``: ``(W, d)`` walkers → ``(W,)`` log
    posterior = ``log_likelihood`` (mean per-run constraint probability over ``keys``, exact
    model) + ``space.log_prior``, all walkers in one jitted ``vmap``. Out-of-bounds walkers and
    NaN are ``−inf``."""
    hist = history_fn(galaxy, resets, space, kernel="exact")

    def one(theta):
        inside = space.in_bounds(theta)
        states, cen = hist(space.clip(theta), keys)  # clipped: keep the simulation finite
        ll = constraints.log_likelihood(constraint.per_run(states, cen, galaxy))
        lp = ll + space.log_prior(theta)
        return jnp.where(inside & ~jnp.isnan(lp), lp, -jnp.inf)

    batched = jax.jit(jax.vmap(one))

    def log_prob(thetas):
        return np.asarray(batched(jnp.asarray(thetas, jnp.float32)), np.float64)

    return log_prob


def run_emcee(log_prob: Callable, space: ParameterSpace, *, n_walkers: int, n_steps: int,
              backend_path: str | os.PathLike, name: str = "ghz", seed: int = 0,
              init_center=None, init_scale: float = 0.05, progress: bool = False) -> emcee.EnsembleSampler:
    """Run (or resume) an ``emcee.EnsembleSampler`` with ``vectorize=True`` and an
    ``emcee.backends.HDFBackend`` at ``backend_path`` (group ``name``).

    A fresh chain starts the walkers at ``init_center`` (default: the prior's mean)
    ``+ init_scale ×`` standard normals, clipped into the bounds, from
    ``fold_in(PRNGKey(seed), 0)``; emcee's own generator is seeded with ``seed``. If the
    backend already holds steps, ``n_steps`` more are appended from its last state and random
    state, so a resumed chain continues the uninterrupted one exactly."""
    backend = emcee.backends.HDFBackend(str(backend_path), name=name)
    resume = os.path.exists(backend_path) and backend.initialized and backend.iteration > 0
    sampler = emcee.EnsembleSampler(n_walkers, space.dim, log_prob, vectorize=True, backend=backend)
    if resume:
        sampler.run_mcmc(None, n_steps, progress=progress)
        return sampler
    backend.reset(n_walkers, space.dim)
    centre = space.prior_mean if init_center is None else jnp.asarray(init_center, jnp.float32)
    z = jax.random.normal(jax.random.fold_in(jax.random.PRNGKey(seed), 0), (n_walkers, space.dim))
    p0 = np.asarray(space.clip(centre + init_scale * z), np.float64)
    state = emcee.State(p0, random_state=np.random.RandomState(seed).get_state())
    sampler.run_mcmc(state, n_steps, progress=progress)
    return sampler


def posterior_summary(sampler: emcee.EnsembleSampler, space: ParameterSpace, *,
                      discard: int = 0, thin: int = 1) -> dict:
    """Median and 16/84 % quantiles of each parameter, the integrated autocorrelation times
    (``tol=0``: a warning, not an error, if the chain is shorter than 50 τ), the mean
    acceptance fraction and the number of samples used."""
    flat = sampler.get_chain(discard=discard, thin=thin, flat=True)
    q = np.percentile(flat, [16, 50, 84], axis=0)
    tau = sampler.get_autocorr_time(discard=discard, tol=0, quiet=True)
    return {
        "names": space.names,
        "median": q[1], "q16": q[0], "q84": q[2],
        "autocorr_time": np.asarray(tau),
        "acceptance": float(np.mean(sampler.acceptance_fraction)),
        "n_samples": int(flat.shape[0]),
        "n_steps": int(sampler.iteration),
    }


def corner_plot(sampler: emcee.EnsembleSampler, space: ParameterSpace, *, discard: int = 0,
                truths=None):
    """A ``corner`` plot of the flattened chain (returns the figure)."""
    import corner

    flat = sampler.get_chain(discard=discard, flat=True)
    return corner.corner(flat, labels=list(space.names), truths=truths,
                         quantiles=[0.16, 0.5, 0.84], show_titles=True)


# ----------------------------------------------------------------------------- validation
def joint_chain_census(galaxy: Galaxy, space: ParameterSpace, theta, n_steps: int,
                       max_states: int = 4096) -> jax.Array:
    """``(n_steps + 1, 4)`` exact expected census ``E[M_σ(t)]`` of a tiny lattice from its
    joint Markov chain, differentiable in θ (autodiff through the chain's matrix powers).

    The chain's states are all ``4^V0`` configurations of the active cells; its one-step
    matrix is the product over cells of the competing-hazards distribution of
    :func:`ghz_jax.model.slot_hazards` (docs/model.md §3, forced colonization by TC neighbours
    included). Valid without resets, with ``spread="none"`` and immediate onset (§9)."""
    geo = galaxy.geometry
    tensor = space.to_tensor(theta)
    if space.base.spread != "none" or galaxy.habitability.onset != "immediate":
        raise ValueError("joint_chain_census: needs spread='none' and Habitability(onset='immediate')")
    V = geo.V0
    if 4**V > max_states:
        raise ValueError(f"4^V0 = {4**V} states exceeds max_states = {max_states}")
    lay = layout(space.base)
    configs = np.array(list(itertools.product(range(4), repeat=V)), np.uint8)
    N = len(configs)
    lattices = np.full((N, geo.n * geo.n), INERT, np.uint8)
    lattices[:, geo.active_index] = configs
    lattices = jnp.asarray(lattices.reshape((N,) + geo.shape))
    table = table_hazards(tensor, lay, None)

    def cell_rows(lat):
        """``(V, 4)`` next-state distribution of each active cell given the configuration."""
        h = slot_hazards(lat, unit_hazards(CellState(lat, table, None, None), "none"),
                         perceive(lat, lay.counted), lay, jnp.ones(geo.shape, bool))
        H = h.sum(0)
        move = jnp.where(H > 0, -jnp.expm1(-H) / jnp.where(H > 0, H, 1.0), 0.0) * h
        target = jnp.moveaxis(jnp.asarray(lay.target)[lat.astype(jnp.int32)], -1, 0)
        rows = jnp.exp(-H)[..., None] * jax.nn.one_hot(lat, 4)
        rows = rows + jnp.sum(move[..., None] * jax.nn.one_hot(target, 4), 0)
        return rows.reshape(-1, 4)[geo.active_index]

    per_cell = jax.vmap(cell_rows)(lattices)  # (N, V, 4)
    Q = per_cell[:, 0]
    for c in range(1, V):  # configurations enumerate cells in product order
        Q = (Q[:, :, None] * per_cell[:, c][:, None, :]).reshape(N, -1)
    counts = jax.nn.one_hot(jnp.asarray(configs), 4).sum(1)  # (N, 4)
    p0 = jnp.zeros(N).at[0].set(1.0)  # every cell in σ = 0

    def body(p, _):
        p = p @ Q
        return p, p @ counts

    _, cen = jax.lax.scan(body, p0, None, length=n_steps)
    return jnp.concatenate([(p0 @ counts)[None], cen])


def gradient_cost(galaxy: Galaxy, resets: Resets, space: ParameterSpace, *, method: str,
                  runs: int = 1, seed: int = 0, chunk: int | None = None,
                  temperature: float = DEFAULT_TEMPERATURE) -> dict:
    """Time and memory of one gradient ``d mean V/V0(t_now) / dθ`` through ``t_now`` steps of
    the relaxed model. ``method``: ``"forward"`` (``jax.jacfwd``: memory independent of the
    horizon) or ``"reverse"`` (``jax.grad`` with ``chunk``-step ``jax.checkpoint`` chunks; no
    checkpointing if ``chunk`` is None). Returns the gradient, compile and run seconds, XLA's
    temporary-buffer estimate and the process's peak resident memory (``ru_maxrss``, which
    includes everything run before in this process; measure in a fresh process)."""
    keys = keys_for(seed, runs)
    f = mean_v_over_v0_fn(galaxy, resets, space, keys, kernel="relaxed", temperature=temperature,
                          chunk=chunk if method == "reverse" else None)
    if method == "forward":
        g = jax.jacfwd(f)
    elif method == "reverse":
        g = jax.grad(f)
    else:
        raise ValueError(f"method={method!r}: allowed ('forward', 'reverse')")
    theta = space.from_tensor()
    t0 = time.perf_counter()
    compiled = jax.jit(g).lower(theta).compile()
    t1 = time.perf_counter()
    grad = jax.block_until_ready(compiled(theta))
    t2 = time.perf_counter()
    mem = compiled.memory_analysis()
    return {
        "method": method, "chunk": chunk, "t_now": galaxy.t_now, "V0": galaxy.geometry.V0,
        "runs": runs, "grad": np.asarray(grad), "compile_s": t1 - t0, "run_s": t2 - t1,
        "xla_temp_bytes": int(getattr(mem, "temp_size_in_bytes", -1)) if mem is not None else -1,
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }
