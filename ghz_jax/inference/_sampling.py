"""Posteriors under Fermi constraints with emcee (docs/model.md §7, §13): the log-probability,
the sampler with its resumable HDF5 backend, summaries and a corner plot."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable

import emcee
import jax
import jax.numpy as jnp
import numpy as np

from ..analysis import constraints
from ..kernels import (
    CellState,
    Kernel,
)
from ..model import (
    Galaxy,
    Resets,
    tc_age,
)
from ._history import history_fn
from ._params import ParameterSpace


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
                  *, keys, kernel: Kernel | str = "exact") -> Callable[[np.ndarray], np.ndarray]:
    """An emcee ``log_prob`` for ``vectorize=True``: ``(W, d)`` walkers → ``(W,)`` log
    posterior = ``log_likelihood`` (mean per-run constraint probability over ``keys``, with
    ``kernel`` as the forward model: ``"exact"``, or the fast ``"clock"`` kernel) +
    ``space.log_prior``, all walkers in one jitted program. Out-of-bounds walkers and NaN are
    ``−inf``. This is the direct (simulator-in-the-loop) chain, for an accelerator; on a CPU
    use the atlas emulator (:func:`~ghz_jax.inference.fit_emulator`)."""
    hist = history_fn(galaxy, resets, space, kernel=kernel)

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


def inference_data(chain, names):
    """An ArviZ ``InferenceData`` of an MCMC chain, for ArviZ's diagnostics and plots.

    Args:
        chain: ``(steps, walkers, d)`` samples (emcee's ``get_chain()``), θ in log10 yr; each
            walker is one ArviZ chain, as ``arviz.from_emcee`` does.
        names: the ``d`` parameter names.

    Returns:
        ``arviz.InferenceData`` with one posterior variable per parameter, ``(chain, draw)``.
    """
    import warnings

    with warnings.catch_warnings():  # ArviZ announces its coming refactor on import
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    chain = np.asarray(chain)
    return az.from_dict(posterior={name: chain[:, :, i].T for i, name in enumerate(names)})


def posterior_summary(sampler: emcee.EnsembleSampler, space: ParameterSpace, *,
                      discard: int = 0, thin: int = 1) -> dict:
    """Quantiles and convergence diagnostics of each parameter of an emcee chain.

    Args:
        sampler: the sampler (or one restored from its HDF5 backend).
        space: the parameter space; its names label the parameters.
        discard: burn-in steps dropped. thin: keep every ``thin``-th step.

    Returns:
        A dict: ``names``; ``median``, ``q16``, ``q84`` (log10 yr); ``autocorr_time``
        (emcee's integrated autocorrelation times, steps; ``tol=0``: a warning, not an error,
        if the chain is shorter than 50 τ); ArviZ's ``ess_bulk``, ``ess_tail``, ``r_hat``
        (over walkers as chains) and ``mcse_mean`` (log10 yr); the mean ``acceptance``
        fraction, ``n_samples`` and ``n_steps``.
    """
    idata = inference_data(sampler.get_chain(discard=discard, thin=thin), space.names)
    import arviz as az  # imported (quietly) by inference_data

    flat = sampler.get_chain(discard=discard, thin=thin, flat=True)
    q = np.percentile(flat, [16, 50, 84], axis=0)
    tau = sampler.get_autocorr_time(discard=discard, tol=0, quiet=True)
    table = az.summary(idata)
    return {
        "names": space.names,
        "median": q[1], "q16": q[0], "q84": q[2],
        "autocorr_time": np.asarray(tau),
        **{col: table[col].to_numpy() for col in ("ess_bulk", "ess_tail", "r_hat", "mcse_mean")},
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
