"""Inference on the transition tensor (docs/model.md §13; needs the ``inference`` extra:
optimistix, emcee, corner).

Everything here is a function of a :class:`~ghz_jax.inference.ParameterSpace` vector θ
(log10 τ / yr) and a fixed set of run keys, so every evaluation of an ensemble observable
uses the same random numbers (common random numbers across θ: a deterministic objective for
the solvers and for MCMC). Run keys are :func:`ghz_jax.ensemble.run_keys`'s.

* :func:`history_fn` — θ ↦ ensemble histories with the exact step (docs/model.md §3) or the relaxed
  one (:class:`ghz_jax.kernels.RelaxedKernel`); differentiable in θ for the latter.
* :func:`quiet_until` — the epoch from which a warm start's tangents need to run
  (``history_fn(grad_from=...)``): before the first TC (the same derivative), or before the TCs
  exceed a fraction of V0.
* :func:`boundary_newton` / :func:`boundary_bisection` — the 1-D Fermi boundary: the θ where
  the ensemble mean ``V/V0(t_now)`` equals a threshold, by ``optimistix.Newton`` (relaxed model,
  forward-mode derivatives) and ``optimistix.Bisection`` (exact model);
  :func:`boundary_by_seed_batches` repeats both over independent seed batches for the Monte
  Carlo uncertainty; ``boundary_newton(..., safeguard=True)`` keeps Newton inside the
  bisection bracket (:class:`SafeguardedNewton`, an optimistix root finder).
* :func:`fit_census` — ``optimistix.least_squares`` (Levenberg–Marquardt or Gauss–Newton) of
  the log-timescales to a target census curve.
* :func:`make_log_prob`, :func:`run_emcee`, :func:`posterior_summary` — an emcee posterior
  under a Fermi constraint (:mod:`ghz_jax.analysis.constraints`) and the space's prior.
* :func:`fit_emulator`, :func:`emulator_log_prob`, :func:`emulator_posterior`,
  :func:`predictive_check` — the emulator route: a logistic-polynomial emulator
  (:class:`LogisticEmulator`) of each constraint's probability fitted to an atlas of simulated
  points, emcee on it in independent ensembles with ArviZ diagnostics, and a posterior
  predictive check by direct re-simulation.
* :func:`joint_chain_census` — the exact expected census of a tiny lattice from its joint
  Markov chain (4^V0 states), for validating gradients.
* :func:`gradient_cost` — time and memory of one gradient through a long horizon.
"""

from ._boundary import (
    BoundaryResult,
    BoundaryTrace,
    Root,
    boundary_bisection,
    boundary_by_seed_batches,
    boundary_newton,
    slice_space,
    trace_boundary,
)
from ._emulator import (
    EmulatorPosterior,
    FitReport,
    LogisticEmulator,
    PredictiveCheck,
    emulator_log_prob,
    emulator_posterior,
    fit_emulator,
    predictive_check,
)
from ._fit import census_curve, fit_census
from ._history import (
    acts_through_tcs,
    history_fn,
    keys_for,
    mean_v_over_v0_fn,
    quiet_epoch,
    quiet_until,
)
from ._params import DTAU_MODES, PRIORS, ParameterSpace
from ._safeguarded import SafeguardedNewton
from ._sampling import (
    FermiConstraint,
    corner_plot,
    inference_data,
    make_log_prob,
    posterior_summary,
    run_emcee,
)
from ._validation import gradient_cost, joint_chain_census
from ._atlas import (
    DISK_VARIABLES,
    RUN_VARIABLES,
    PointSimulator,
    atlas_points,
    axis_name,
    grid_axes,
    grid_shape,
    grid_points,
    process_points,
    run_quantities,
    run_variables,
)
from ._atlas_data import (
    ALL_TESTS,
    DISK_TESTS,
    TESTS,
    assemble_atlas,
    atlas_counts,
    merge_atlas,
    open_atlas,
    save_atlas,
    summaries,
)
from ._atlas_run import AtlasSetup, atlas, atlas_setup, part_path, run_atlas
