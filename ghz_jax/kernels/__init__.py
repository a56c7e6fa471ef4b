"""Samplers of the one rule of :mod:`ghz_jax.model` (docs/model.md §3): the reference step,
the fast hazard-clock kernel and the differentiable relaxed kernel."""

from ._clock import ClockState, make_clock_model
from ._exact import CellState, Model, make_model, unit_hazards
from ._relaxed import (
    DEFAULT_TEMPERATURE,
    RelaxedState,
    category_logits,
    conditional_perturbed,
    gumbel,
    make_relaxed_model,
    rollout,
    sample_categories,
)
