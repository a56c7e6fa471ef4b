"""Inference on the transition tensor (docs/model.md §13): the parameter space, ensemble
functions of θ for any kernel, boundaries by optimistix, census fits, and emcee sampling
under Fermi constraints. Needs the ``inference`` extra (optimistix, emcee, corner)."""

from ._drivers import (
    BoundaryResult,
    FermiConstraint,
    Root,
    boundary_bisection,
    boundary_by_seed_batches,
    boundary_newton,
    census_curve,
    corner_plot,
    fit_census,
    gradient_cost,
    history_fn,
    joint_chain_census,
    keys_for,
    make_log_prob,
    mean_v_over_v0_fn,
    posterior_summary,
    run_emcee,
)
from ._params import DTAU_MODES, PRIORS, ParameterSpace
