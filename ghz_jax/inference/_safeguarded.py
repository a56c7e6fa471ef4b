"""A bracket-safeguarded Newton root finder for optimistix (docs/model.md §13).

Newton on a Monte Carlo objective whose derivative estimate can be several times too shallow
(the straight-through gradient across a steep drop of ⟨V/V0⟩) overshoots and need not converge
(experiments/fermi_atlas.md §3). This solver keeps the bracket ``[lower, upper]`` that the
signs of ``f`` establish, takes the Newton step when it lands strictly inside the current
bracket and the bisection midpoint otherwise (the rule of Numerical Recipes' ``rtsafe``), so it
converges whenever bisection does and at Newton's rate where the derivative is good."""

from __future__ import annotations

from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Scalar


class _SafeguardedState(eqx.Module):
    """``lower``, ``upper``: the bracket (scalars); ``flip``: ``f(lower) > 0``;
    ``bracketed``: the initial ends have opposite signs; ``error``: ``f`` at the last iterate;
    ``step``: the last step's length (``inf`` before the first)."""

    lower: Scalar
    upper: Scalar
    flip: Bool[Array, ""]
    bracketed: Bool[Array, ""]
    error: Float[Array, ""]
    step: Float[Array, ""]


class SafeguardedNewton(optx.AbstractRootFinder):
    """Newton's method inside a bisection bracket, for scalar ``fn`` (``R → R``).

    Options ``lower`` and ``upper`` give the initial bracket; ``fn`` is evaluated there once
    (forward only). Each step evaluates ``fn`` and its derivative by one ``jax.jvp``, shrinks
    the bracket by the sign of ``fn``, and moves to the Newton iterate if it lies strictly
    inside the new bracket, else to its midpoint. Stops when the bracket is narrower than
    ``atol + rtol·|y|``, or when the last step is and ``|fn| < atol``. If the ends do not
    bracket a root, steps stay clipped to ``[lower, upper]`` and the bracket never shrinks.

    Attributes:
        rtol, atol: the tolerances (in ``y`` and, for ``atol``, in ``fn``).
    """

    rtol: float
    atol: float
    norm: ClassVar = jnp.abs

    def init(self, fn, y, args, options: dict[str, Any], f_struct, aux_struct, tags):
        del aux_struct, tags
        lower = jnp.asarray(options["lower"], f_struct.dtype)
        upper = jnp.asarray(options["upper"], f_struct.dtype)
        if jnp.shape(y) != () or f_struct.shape != ():
            raise ValueError("SafeguardedNewton finds roots of scalar functions of a scalar")
        f_lower, f_upper = fn(lower, args)[0], fn(upper, args)[0]
        inf = jnp.array(jnp.inf, f_struct.dtype)
        return _SafeguardedState(lower, upper, f_lower > 0, (f_lower > 0) != (f_upper > 0), inf, inf)

    def step(self, fn, y, args, options, state, tags):
        del options, tags
        (f, aux), (df, _) = jax.jvp(lambda x: fn(x, args), (y,), (jnp.ones_like(y),))
        bracketed = state.bracketed
        below = state.flip ^ (f < 0)  # y lies on the lower end's side of the root
        lower = jnp.where(bracketed & below, y, state.lower)
        upper = jnp.where(bracketed & ~below, y, state.upper)
        newton = y - f / df
        inside = jnp.isfinite(newton) & (newton > lower) & (newton < upper)
        new_y = jnp.where(inside, newton, jnp.where(bracketed, 0.5 * (lower + upper),
                                                    jnp.clip(newton, lower, upper)))
        new_y = jnp.where(jnp.isfinite(new_y), new_y, 0.5 * (lower + upper))
        return new_y, _SafeguardedState(lower, upper, state.flip, bracketed, f,
                                        jnp.abs(new_y - y)), aux

    def terminate(self, fn, y, args, options, state, tags):
        del fn, args, options, tags
        scale = self.atol + self.rtol * jnp.abs(y)
        narrow = state.bracketed & (jnp.abs(state.upper - state.lower) < scale)
        settled = (state.step < scale) & (jnp.abs(state.error) < self.atol)
        return narrow | settled, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}
