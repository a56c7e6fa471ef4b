"""Samplers of the one rule of :mod:`ghz_jax.model` (docs/model.md §3, §10).

They are kernel objects with one interface (:class:`Kernel`): the reference step
(:class:`ExactKernel`), the fast hazard-clock kernel (:class:`ClockKernel`, the default) and
the differentiable relaxed kernel (:class:`RelaxedKernel`). :func:`as_kernel` maps a
configuration's name to an object; nothing inside the package dispatches on a kernel's name."""

from ._base import Kernel, Model
from ._clock import (
    NEVER,
    ORIGIN_FORCED,
    ORIGIN_INITIAL,
    ORIGIN_INTRINSIC,
    ORIGIN_RESET,
    CellRecord,
    ClockKernel,
    ClockState,
    ClockTables,
    clock_tables,
    event_capacity,
)
from ._exact import CellState, ExactKernel, make_model, unit_hazards
from ._relaxed import (
    DEFAULT_TEMPERATURE,
    MODES,
    RelaxedKernel,
    RelaxedState,
    category_logits,
    conditional_perturbed,
    gumbel,
    make_relaxed_model,
    sample_categories,
)
from ._rollout import rollout

#: The kernels by the name the configuration's ``run.kernel`` gives them.
KERNELS: dict[str, type[Kernel]] = {k.name: k for k in (ClockKernel, ExactKernel, RelaxedKernel)}


def as_kernel(kernel: Kernel | str) -> Kernel:
    """A kernel object from an object or a name: the one place where a name becomes a kernel.

    A name (``"clock"``, ``"exact"``, ``"relaxed"``) gives the kernel with default options;
    an unknown name raises ``ValueError``."""
    if isinstance(kernel, Kernel):
        return kernel
    if kernel not in KERNELS:
        raise ValueError(f"kernel = {kernel!r}: allowed {tuple(KERNELS)} or a Kernel object")
    return KERNELS[kernel]()
