"""Waiting-time readings of an intrinsic timescale ``τ ± δτ`` (docs/model.md §2a).

The paper gives each element as ``τ ± δτ`` without saying how it becomes a per-step
probability. ``tensor.waiting`` chooses the reading of the intrinsic (k = 0) elements:

* ``"memoryless"`` (default): a constant hazard ``dt/τ'``, ``τ'`` drawn by the spread (§2);
* ``"uniform"``: a *timer*; the sojourn before the transition lasts
  ``T = max(U[τ − δτ, τ + δτ], dt)``;
* ``"gamma"``: a timer with a gamma law of mean ``τ`` and standard deviation ``δτ`` (shape
  ``(τ/δτ)²``, scale ``δτ²/τ``); ``δτ = τ`` is the exponential law, the memoryless reading
  with spread ``"none"``; ``δτ = 0`` is the fixed duration ``τ`` under either timer.

A timer runs on the cell's *clock age* ``a``: the steps since it entered its state in which its
channels were on (after its onset, not hit by a reset). The cell leaves in the step in which
its earliest timer ends; in discrete time that is the per-step hazard
``H(a) = −ln(S(a + 1) / S(a))`` with ``S(a) = P(T ≥ a)``, constant within the step and competing
with the forced channels by the rule of §3. Forced channels stay hazards per neighbour.

The functions here are the one statement of these laws: the reference step reads
:func:`age_hazard`, the clock kernel draws :func:`event_time`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._tensor import draw_tau
from ._time import DT_MYR


def is_timer(waiting: str) -> bool:
    """Whether a reading makes intrinsic elements timers (``"uniform"``, ``"gamma"``)."""
    return waiting != "memoryless"


def _fixed(tau, dtau):
    # δτ = 0: the duration is exactly τ.
    return dtau <= 0.0


def _gamma_law(tau, dtau, fixed):
    """Shape ``(τ/δτ)²`` and scale ``δτ²/τ`` of the gamma law (placeholders 1 where fixed or
    τ = inf, whose durations are set apart)."""
    shape = jnp.where(fixed, 1.0, (tau / jnp.where(fixed, 1.0, dtau)) ** 2)
    return jnp.where(jnp.isfinite(shape), shape, 1.0), jnp.where(fixed, 1.0, dtau**2 / tau)


def survival(waiting: str, tau, dtau, age) -> jax.Array:
    """``S(a) = P(T ≥ a)`` of a timer's duration ``T`` at clock ages ``a`` (steps, Myr).

    Args:
        waiting: ``"uniform"`` or ``"gamma"``.
        tau: mean durations τ, Myr (``inf``: never).
        dtau: their spreads δτ, Myr, broadcasting with ``tau``.
        age: clock ages ``a ≥ 0``, steps (1 Myr), broadcasting with both.

    Returns:
        float32 survival probabilities in ``[0, 1]``, of the broadcast shape.
    """
    age = jnp.asarray(age, jnp.float32)
    fixed = _fixed(tau, dtau)
    s_fixed = (age <= tau).astype(jnp.float32)
    if waiting == "uniform":
        lo, hi = tau - dtau, tau + dtau
        s = jnp.clip((hi - age) / jnp.where(fixed, 1.0, hi - lo), 0.0, 1.0)
        s = jnp.where(age <= DT_MYR, 1.0, s)  # T ≥ dt: the clip of the draw at the step
    else:
        shape, scale = _gamma_law(tau, dtau, fixed)
        s = jax.scipy.special.gammaincc(shape, age / scale)
    return jnp.where(jnp.isfinite(tau), jnp.where(fixed, s_fixed, s), 1.0)


def age_hazard(waiting: str, tau, dtau, age) -> jax.Array:
    """Per-step hazard ``H(a) = −ln(S(a + 1) / S(a))`` of a timer at clock age ``a``.

    ``inf`` where the timer must end in this step (``S(a + 1) = 0``, or the float32 tail
    ``S(a) = 0``): a certain transition, as for an element with ``p = 1`` (§3).

    Args:
        waiting: ``"uniform"`` or ``"gamma"``.
        tau: mean durations τ, Myr.
        dtau: spreads δτ, Myr.
        age: clock ages, steps.

    Returns:
        float32 hazards per step, of the broadcast shape.
    """
    s0 = survival(waiting, tau, dtau, age)
    s1 = survival(waiting, tau, dtau, jnp.asarray(age, jnp.float32) + DT_MYR)
    h = jnp.log(jnp.where(s0 > 0, s0, 1.0)) - jnp.log(jnp.where(s1 > 0, s1, 1.0))
    # max: float32 rounding of the gamma survival must never make a hazard negative.
    return jnp.where(s1 > 0, jnp.maximum(h, 0.0), jnp.inf)


def draw_duration(waiting: str, tau, dtau, u, key) -> jax.Array:
    """A timer's duration ``T`` (Myr, continuous), by its reading's law.

    Args:
        waiting: ``"uniform"`` (drawn from ``u``) or ``"gamma"`` (drawn with ``key``).
        tau: mean durations τ, Myr.
        dtau: spreads δτ, Myr, of the shape of ``tau``.
        u: uniforms in ``[0, 1)`` of the shape of ``tau`` (``"uniform"``).
        key: a key for ``jax.random.gamma`` (``"gamma"``), one draw per element of ``tau``.

    Returns:
        float32 durations ``T`` (``inf`` for ``τ = inf``), of the shape of ``tau``.
    """
    fixed = _fixed(tau, dtau)
    if waiting == "uniform":
        t = draw_tau(tau, dtau, u)  # the same clipped uniform law as the spread's τ'
    else:
        shape, scale = _gamma_law(tau, dtau, fixed)
        t = jax.random.gamma(key, shape, jnp.shape(tau)) * scale
    return jnp.where(jnp.isfinite(tau), jnp.where(fixed, tau, t), jnp.inf)


def event_time(waiting: str, tau, dtau, duration, w) -> jax.Array:
    """Clock-age time at which a timer fires, under the per-step hazards of :func:`age_hazard`.

    The step ``m = floor(T)`` of the drawn ``duration`` has the law ``P(m ≥ a) = S(a)``; within
    it the event sits at the truncated-exponential position of the constant hazard ``H(m)``
    (``w`` uniform), so that it competes with the other channels exactly as in the reference
    step (docs/model.md §3, §10.2).

    Args:
        waiting: ``"uniform"`` or ``"gamma"``.
        tau, dtau: the timer's law, Myr.
        duration: ``T`` from :func:`draw_duration`, Myr.
        w: uniforms in ``[0, 1)``, of the shape of ``duration``.

    Returns:
        float32 times ``m + s``, ``0 ≤ s < 1``, in steps of clock age (``inf``: never).
    """
    m = jnp.floor(jnp.where(jnp.isfinite(duration), duration, 0.0))
    h = age_hazard(waiting, tau, dtau, m)
    # 1 − e^{−H} > 0 unless H = 0 (then the position is uniform); H = inf puts it at 0.
    q = -jnp.expm1(-h)
    s = jnp.where(h > 0, -jnp.log1p(-w * q) / jnp.where(h > 0, h, 1.0), w)
    s = jnp.where(jnp.isinf(h), 0.0, jnp.minimum(s, jnp.nextafter(jnp.float32(1.0), 0.0)))
    return jnp.where(jnp.isfinite(duration), m + s, jnp.inf)
