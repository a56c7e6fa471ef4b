"""ghz_jax: the Vukotić & Ćirković (2012) probabilistic cellular automaton of the Galactic
Habitable Zone, in JAX. See README.md and docs/model.md; the specification is MODEL.md."""

from .galaxy import Galaxy, Geometry, Habitability, InputCurve, load_curve
from .resets import Resets
from .simulation import Ensemble, RunSpec, memory_estimate, simulate
from .step import census, make_model
from .tensor import TransitionTensor, fiducial, stack

__all__ = [
    "Ensemble",
    "Galaxy",
    "Geometry",
    "Habitability",
    "InputCurve",
    "Resets",
    "RunSpec",
    "TransitionTensor",
    "census",
    "fiducial",
    "load_curve",
    "make_model",
    "memory_estimate",
    "simulate",
    "stack",
]
