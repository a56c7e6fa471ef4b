"""Parameter space for inference: a flat vector θ of log-timescales → a transition tensor.

docs/model.md §2 (the k = 0..4 elements are timescales τ ± δτ) and §7 (a constraint's probability
over runs is the likelihood; here are the priors that go with it). ``θ_a = log10(τ_a / yr)``
for each *free* parameter ``a``; a parameter may tie several elements to one timescale (e.g.
the colonization pair ``P_134 = P_234``). Every other element keeps the base tensor's value.

:meth:`ParameterSpace.to_tensor` is pure jnp, so it works under ``jit``, ``vmap`` (a batch of
θ of shape ``(..., d)`` gives a batched tensor with a leading points axis) and autodiff.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import DT_MYR, UNITS, TransitionTensor

PRIORS = ("uniform", "gaussian")
DTAU_MODES = ("relative", "fixed")
_LOG10_MYR_PER_YR = float(np.log10(UNITS["yr"]))
#: log10 of the step dt = 1 Myr in yr (= 6): the smallest lower bound on θ.
_LOG10_STEP_YR = float(np.log10(DT_MYR / UNITS["yr"]))


def _as_group(spec: str | Sequence[str]) -> tuple[str, ...]:
    """``"P_134"``, ``"P_134=P_234"`` or ``("P_134", "P_234")`` → a tuple of element names."""
    if isinstance(spec, str):
        return tuple(p.strip() for p in spec.split("="))
    return tuple(spec)


class ParameterSpace(eqx.Module):
    """Free log-timescales of a base tensor, with bounds and a prior.

    Attributes:
        base: the tensor supplying every fixed element, the spread mode and conversion.
        free: ``(d,)`` groups of element names (static); group ``a`` shares ``τ = 10^θ_a`` yr.
        lower, upper: ``(d,)`` bounds on θ, log10 yr; ``lower >= 6`` (the step dt = 1 Myr).
        prior: ``"uniform"`` on the box, or ``"gaussian"`` (``prior_mean``, ``prior_sigma``,
            log10 yr) truncated to the box.
        dtau: ``"relative"`` (default: a freed element keeps its δτ/τ) or ``"fixed"`` (keeps
            δτ in Myr).

    Construct with element groups as strings (``"P_310"``, ``"P_134=P_234"``) or tuples."""

    base: TransitionTensor
    free: tuple[tuple[str, ...], ...] = eqx.field(static=True)
    lower: jax.Array
    upper: jax.Array
    prior: str = eqx.field(static=True)
    prior_mean: jax.Array
    prior_sigma: jax.Array
    dtau: str = eqx.field(static=True)

    def __init__(self, base: TransitionTensor, free, lower, upper, prior: str = "uniform",
                 prior_mean=None, prior_sigma=None, dtau: str = "relative"):
        groups = tuple(_as_group(f) for f in ([free] if isinstance(free, str) else free))
        errors = []
        for g in groups:
            for name in g:
                if name not in base.elements:
                    errors.append(f"{name}: not an element of the base tensor {base.elements}")
        flat = [n for g in groups for n in g]
        if len(set(flat)) != len(flat):
            errors.append(f"free: an element appears twice in {groups}")
        if not groups:
            errors.append("free: need at least one parameter")
        d = len(groups)
        lower = np.broadcast_to(np.asarray(lower, np.float32), (d,))
        upper = np.broadcast_to(np.asarray(upper, np.float32), (d,))
        if not np.all(np.isfinite(lower) & np.isfinite(upper) & (lower < upper)):
            errors.append(f"bounds: need finite lower < upper, got {lower}, {upper}")
        elif np.any(lower < _LOG10_STEP_YR - 1e-6):
            # θ is log10(τ / yr): a bound below 6 is a timescale below the 1-Myr step, most
            # likely log10 Myr given for log10 yr (docs/model.md §2).
            errors.append(f"bounds: lower = {lower} log10 yr is below the step dt = 1 Myr "
                          f"(log10 yr = {_LOG10_STEP_YR:g}); θ is log10(τ / yr), not Myr")
        if prior not in PRIORS:
            errors.append(f"prior={prior!r}: allowed {PRIORS}")
        if prior == "gaussian":
            if prior_mean is None or prior_sigma is None:
                errors.append("prior='gaussian' needs prior_mean and prior_sigma (log10 yr)")
            elif not np.all(np.asarray(prior_sigma) > 0):
                errors.append(f"prior_sigma = {prior_sigma}: must be > 0")
        if dtau not in DTAU_MODES:
            errors.append(f"dtau={dtau!r}: allowed {DTAU_MODES}")
        if errors:
            raise ValueError("invalid parameter space:\n  " + "\n  ".join(errors))
        if base.tau_myr.ndim != 1:
            raise ValueError("base: a single (unbatched) tensor is required")
        self.base = base
        self.free = groups
        self.lower = jnp.asarray(lower)
        self.upper = jnp.asarray(upper)
        self.prior = prior
        mean = (lower + upper) / 2 if prior_mean is None else prior_mean
        sigma = (upper - lower) if prior_sigma is None else prior_sigma
        self.prior_mean = jnp.broadcast_to(jnp.asarray(mean, jnp.float32), (d,))
        self.prior_sigma = jnp.broadcast_to(jnp.asarray(sigma, jnp.float32), (d,))
        self.dtau = dtau

    # ----------------------------------------------------------------- structure
    @property
    def dim(self) -> int:
        return len(self.free)

    @property
    def names(self) -> tuple[str, ...]:
        """Labels of the parameters, e.g. ``"log10 τ[P_134=P_234]/yr"``."""
        return tuple(f"log10 τ[{'='.join(g)}]/yr" for g in self.free)

    def _indices(self) -> list[np.ndarray]:
        return [np.array([self.base.index(n) for n in g]) for g in self.free]

    # ----------------------------------------------------------------- maps
    def to_tensor(self, theta) -> TransitionTensor:
        """``θ`` ``(..., d)`` (log10 yr) → tensor with ``tau_myr`` of shape ``(..., n_el)``."""
        theta = jnp.asarray(theta, jnp.float32)
        batch = theta.shape[:-1]
        base_tau = jnp.broadcast_to(self.base.tau_myr, batch + self.base.tau_myr.shape)
        tau = base_tau
        dtau = jnp.broadcast_to(self.base.dtau_myr, tau.shape)
        for a, idx in enumerate(self._indices()):
            new = jnp.power(10.0, theta[..., a] + _LOG10_MYR_PER_YR)[..., None]
            tau = tau.at[..., idx].set(new)
            if self.dtau == "relative":
                dtau = dtau.at[..., idx].set(self.base.dtau_myr[idx] / self.base.tau_myr[idx] * new)
        reset = jnp.broadcast_to(self.base.reset, batch + self.base.reset.shape)
        return TransitionTensor(self.base.elements, tau, dtau, reset, self.base.spread,
                                self.base.conversion, self.base.waiting)

    def from_tensor(self, tensor: TransitionTensor | None = None) -> jax.Array:
        """``(d,)`` θ of a tensor (default: the base); a tied group takes its first element."""
        tensor = self.base if tensor is None else tensor
        idx = np.array([i[0] for i in self._indices()])
        return jnp.log10(tensor.tau_myr[..., idx]) - _LOG10_MYR_PER_YR

    # ----------------------------------------------------------------- bounds and prior
    def in_bounds(self, theta) -> jax.Array:
        """``(...)`` bool: θ inside ``[lower, upper]`` (and finite)."""
        theta = jnp.asarray(theta)
        return jnp.all((theta >= self.lower) & (theta <= self.upper), axis=-1)

    def clip(self, theta) -> jax.Array:
        return jnp.clip(theta, self.lower, self.upper)

    def log_prior(self, theta) -> jax.Array:
        """``(...)`` log prior density of θ (normalized on the box); ``−inf`` outside."""
        theta = jnp.asarray(theta, jnp.float32)
        if self.prior == "uniform":
            lp = -jnp.sum(jnp.log(self.upper - self.lower)) * jnp.ones(theta.shape[:-1])
        else:
            z = (theta - self.prior_mean) / self.prior_sigma
            cdf = jax.scipy.stats.norm.cdf
            mass = cdf((self.upper - self.prior_mean) / self.prior_sigma) - cdf(
                (self.lower - self.prior_mean) / self.prior_sigma)
            lp = jnp.sum(-0.5 * z**2 - jnp.log(self.prior_sigma * jnp.sqrt(2 * jnp.pi) * mass), -1)
        return jnp.where(self.in_bounds(theta), lp, -jnp.inf)

    def sample_prior(self, key, n: int) -> jax.Array:
        """``(n, d)`` draws from the prior (truncated normal or uniform on the box)."""
        if self.prior == "uniform":
            u = jax.random.uniform(key, (n, self.dim))
            return self.lower + u * (self.upper - self.lower)
        lo = (self.lower - self.prior_mean) / self.prior_sigma
        hi = (self.upper - self.prior_mean) / self.prior_sigma
        z = jax.random.truncated_normal(key, lo, hi, (n, self.dim))
        return self.prior_mean + self.prior_sigma * z
