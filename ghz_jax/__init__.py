"""ghz_jax: the Vukotić & Ćirković (2012) probabilistic cellular automaton of the Galactic
Habitable Zone, in JAX. See README.md and docs/model.md; the specification is MODEL.md.

The inference layer (optimistix, emcee; the ``inference`` extra) is imported on demand:
``ghz_jax.inference`` and ``ghz_jax.constraints``."""

from .config import ConfigError, Resolved, default_config, resolve
from .galaxy import Galaxy, Geometry, Habitability, InputCurve, load_curve
from .params import ParameterSpace
from .relaxed import make_relaxed_model
from .resets import Resets
from .results import load as load_results
from .results import save as save_results
from .simulation import Ensemble, RunSpec, memory_estimate, simulate
from .step import census, make_model
from .tensor import TransitionTensor, fiducial, stack

__all__ = [
    "ConfigError",
    "Ensemble",
    "Galaxy",
    "Geometry",
    "Habitability",
    "InputCurve",
    "ParameterSpace",
    "Resets",
    "Resolved",
    "RunSpec",
    "TransitionTensor",
    "census",
    "default_config",
    "fiducial",
    "load_curve",
    "load_results",
    "make_model",
    "make_relaxed_model",
    "memory_estimate",
    "resolve",
    "save_results",
    "simulate",
    "stack",
]
