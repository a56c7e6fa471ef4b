"""Samplers of the one rule of :mod:`ghz_jax.model` (docs/model.md §3, §10).

They are kernel objects with one interface (:class:`Kernel`): the reference step
(:class:`ExactKernel`), the fast hazard-clock kernel (:class:`ClockKernel`, the default), the event-driven kernel
(:class:`EventKernel`) and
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
from ._event import EventKernel, EventState
from ._exact import CellState, ExactKernel, make_model, unit_hazards
from ._native import cache_folder, forcing_change_available, native_library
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
KERNELS: dict[str, type[Kernel]] = {k.name: k for k in (ClockKernel, EventKernel, ExactKernel,
                                                       RelaxedKernel)}


#: Names ``run.kernel`` takes: a kernel's, or ``"auto"`` (:func:`as_kernel`).
KERNEL_NAMES: tuple[str, ...] = (*KERNELS, "auto")


def as_kernel(kernel: Kernel | str) -> Kernel:
    """A kernel object from an object or a name: the one place where a name becomes a kernel.

    A name (``"clock"``, ``"event"``, ``"exact"``, ``"relaxed"``) gives the kernel with default
    options; ``"auto"`` picks by device (docs/model.md §10.4): the event kernel on a CPU, where
    dense passes over the lattice dominate, the clock kernel on an accelerator, where they are
    cheap. An unknown name raises ``ValueError``."""
    if isinstance(kernel, Kernel):
        return kernel
    if kernel == "auto":
        import jax

        return EventKernel() if jax.default_backend() == "cpu" else ClockKernel()
    if kernel not in KERNELS:
        raise ValueError(f"kernel = {kernel!r}: allowed {KERNEL_NAMES} or a Kernel object")
    return KERNELS[kernel]()
