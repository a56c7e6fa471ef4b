"""ghz_jax: the Vukotić & Ćirković (2012) probabilistic cellular automaton of the Galactic
Habitable Zone, in JAX. The specification is docs/model.md.

The package is layered; each layer imports only the ones below it:

* :mod:`ghz_jax.model`: units, the transition tensor, the Galaxy, resets, the rule;
* :mod:`ghz_jax.kernels`: the samplers of the rule (exact, clock, relaxed);
* :mod:`ghz_jax.ensemble`: runs, the scan/vmap/shard driver, memory, checkpoints;
* :mod:`ghz_jax.analysis`: clusters, the paper's statistics, Fermi constraints;
* :mod:`ghz_jax.io`: the configuration schema and the results file;
* :mod:`ghz_jax.plots` and :mod:`ghz_jax.inference` (optimistix, emcee; the ``inference``
  extra, imported on demand);
* :mod:`ghz_jax.cli`: the ``ghz-jax`` command.

The names below are the public surface; each is re-exported from its layer."""

from .ensemble import Ensemble, ProgramCache, RunSpec, memory_estimate, simulate
from .io import (
    ConfigError,
    Resolved,
    default_config,
    load_results,
    open_results,
    resolve,
    save_results,
)
from .kernels import (
    ClockKernel,
    EventKernel,
    ExactKernel,
    Kernel,
    RelaxedKernel,
    make_model,
    make_relaxed_model,
)
from .model import (
    Galaxy,
    Geometry,
    Habitability,
    InputCurve,
    ParameterError,
    PolarGeometry,
    Resets,
    RotationCurve,
    TransitionTensor,
    Weights,
    census,
    fiducial,
    load_curve,
    stack,
)

__all__ = [
    "ClockKernel",
    "EventKernel",
    "ConfigError",
    "Ensemble",
    "ExactKernel",
    "Galaxy",
    "Geometry",
    "Habitability",
    "InputCurve",
    "Kernel",
    "ParameterError",
    "ParameterSpace",
    "PolarGeometry",
    "ProgramCache",
    "RelaxedKernel",
    "Resets",
    "Resolved",
    "RotationCurve",
    "RunSpec",
    "TransitionTensor",
    "Weights",
    "census",
    "default_config",
    "fiducial",
    "load_curve",
    "load_results",
    "make_model",
    "make_relaxed_model",
    "memory_estimate",
    "open_results",
    "resolve",
    "save_results",
    "simulate",
    "stack",
]


def __getattr__(name):
    # ParameterSpace lives in the inference layer; importing it eagerly would load optimistix.
    if name == "ParameterSpace":
        from .inference._params import ParameterSpace

        return ParameterSpace
    raise AttributeError(f"module 'ghz_jax' has no attribute {name!r}")
