"""A census fit (docs/model.md §13): ``optimistix.least_squares`` of the log-timescales to a
target census curve."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optimistix as optx

from ..kernels import (
    DEFAULT_TEMPERATURE,
)
from ..model import (
    Galaxy,
    Resets,
)
from ._history import history_fn
from ._params import ParameterSpace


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
