"""How to run an ensemble, not the physics (docs/model.md §11, §12.1).

Runs, seeds, chunks, snapshot epochs, batching; the per-run keys; the block of runs of one
process."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..kernels import KERNEL_NAMES, ClockKernel, Kernel, as_kernel
from ..model import Galaxy, ParameterError, Problem, TransitionTensor, stack
from ..model import run_keys as keys_for_runs

DEFAULT_EPOCHS = tuple(range(9000, 10001, 100))


BATCHING = ("auto", "map", "vmap")


@dataclass(frozen=True)
class RunSpec:
    """How to run an ensemble (not the physics): the ``[run]`` keys of the configuration.

    Every problem found is raised at once as a :class:`~ghz_jax.model.ParameterError` (kind
    ``"RunSpec"``, names led by ``run.``); epochs are checked against ``t_now`` by
    :meth:`validate_for`.

    Attributes:
        runs: Monte Carlo runs per tensor point (1–100 000).
        seed: base seed; run ``r`` uses ``fold_in(PRNGKey(seed), first_run + r)``
            (docs/model.md §11).
        first_run: id of the first run (to split one ensemble over hosts, docs/model.md §12.1).
        chunk_steps: steps (Myr) per compiled ``scan`` chunk; progress, checkpoints and
            snapshots happen between chunks, and the result does not depend on it.
        snapshot_epochs: steps at which the full lattice and TC ages are kept; stored sorted
            and without repeats.
        kernel: the sampler, a :class:`~ghz_jax.kernels.Kernel` object or its name, turned
            into the object here: :class:`~ghz_jax.kernels.ClockKernel` (default, the fast
            hazard-clock kernel), :class:`~ghz_jax.kernels.ExactKernel` (the reference step)
            or :class:`~ghz_jax.kernels.RelaxedKernel`. The clock and reference kernels are
            exact in distribution but draw different random numbers; the relaxed kernel's
            ``"st"`` lattice is the reference step's bit for bit (docs/model.md §10).
        batching: how the members (points × runs) on one device are advanced: ``"map"`` one
            after another, ``"vmap"`` as one vectorised program, ``"auto"`` (default) ``"map"``
            on CPU and ``"vmap"`` on accelerators. The result is bitwise the same either way;
            see :func:`~ghz_jax.ensemble.resolve_batching` for why it matters for speed.
    """

    runs: int = 10
    seed: int = 0
    first_run: int = 0
    chunk_steps: int = 500
    snapshot_epochs: tuple[int, ...] = DEFAULT_EPOCHS
    kernel: Kernel | str = ClockKernel()
    batching: str = "auto"

    def __post_init__(self):
        if not isinstance(self.kernel, Kernel) and self.kernel not in KERNEL_NAMES:
            raise ParameterError("RunSpec", [Problem(
                "kernel", f"allowed {KERNEL_NAMES} or a Kernel object", value=self.kernel,
                allowed=str(KERNEL_NAMES))], namespace="run.")
        object.__setattr__(self, "kernel", as_kernel(self.kernel))
        def _is_int(v) -> bool:  # Python or NumPy, not a bool
            return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))

        # Every problem at once, named by field (ParameterError kind "RunSpec"); the fields are
        # the [run] keys of the configuration, hence the "run." in the messages.
        problems = []
        if self.batching not in BATCHING:
            problems.append(Problem("batching", f"allowed {BATCHING}", self.batching, str(BATCHING)))
        checks = [
            ("runs", self.runs, 1, 100_000),
            ("seed", self.seed, 0, 2**31 - 1),
            ("first_run", self.first_run, 0, 2**31 - 1),
            ("chunk_steps", self.chunk_steps, 1, 1_000_000),
        ]
        for name, v, lo, hi in checks:
            if not (_is_int(v) and lo <= v <= hi):
                problems.append(Problem(name, f"must be an integer in [{lo}, {hi}]", v,
                                        f"integer in [{lo}, {hi}]"))
        if (not problems and _is_int(self.runs) and _is_int(self.first_run)
                and self.first_run + self.runs - 1 > 2**31 - 1):
            problems.append(Problem(  # run ids are int32 (docs/model.md §11)
                "first_run", f"first_run + runs - 1 = {self.first_run + self.runs - 1} exceeds "
                f"the largest run id 2**31 - 1", self.first_run, f"integer in [0, {2**31 - self.runs}]"))
        try:
            epochs = list(self.snapshot_epochs)
        except TypeError:
            epochs = None
        if epochs is None or not all(_is_int(e) for e in epochs):
            problems.append(Problem("snapshot_epochs", "must be a sequence of integers (steps)",
                                    self.snapshot_epochs, "integers in [0, t_now]"))
        if problems:
            raise ParameterError("RunSpec", problems, namespace="run.")
        object.__setattr__(self, "snapshot_epochs", tuple(sorted(set(int(e) for e in epochs))))

    def validate_for(self, galaxy: Galaxy):
        """Check that every snapshot epoch lies in ``[0, t_now]`` (steps) of a galaxy.

        Raises :class:`~ghz_jax.model.ParameterError` (kind ``"RunSpec"``, param
        ``"snapshot_epochs"``) naming the epochs outside."""
        bad = [e for e in self.snapshot_epochs if not 0 <= e <= galaxy.t_now]
        if bad:
            raise ParameterError("RunSpec", Problem(
                "snapshot_epochs", f"{bad} must lie in [0, t_now = {galaxy.t_now}]", bad,
                f"integers in [0, {galaxy.t_now}]", show_value=False), namespace="run.")


def n_points(tensor: TransitionTensor) -> int | None:
    """Points in a batched tensor (leading axis), or ``None`` for a single tensor."""
    return None if jnp.ndim(tensor.tau_myr) == 1 else int(jnp.shape(tensor.tau_myr)[0])


def as_batch(tensor: TransitionTensor) -> TransitionTensor:
    """The tensor as a batch of points: a single tensor becomes a batch of one (leading axis).

    Raises :class:`~ghz_jax.model.ParameterError` for a tensor of more than one batch axis
    (e.g. a grid of points): a run takes a flat batch (``stack`` or a reshape makes one)."""
    if jnp.ndim(tensor.tau_myr) > 2:
        raise ParameterError("TransitionTensor", Problem(
            "tensor", f"batch shape {tuple(jnp.shape(tensor.tau_myr)[:-1])}: a run takes one "
            "tensor or a flat batch of points (one leading axis); flatten the grid first",
            None, "one batch axis", show_value=False))
    return stack([tensor]) if n_points(tensor) is None else tensor


def process_share(spec: RunSpec, process_index: int, process_count: int) -> RunSpec:
    """The block of runs of one process of a multi-host ensemble (``jax.distributed``).

    Runs never interact, so hosts need no collectives; :func:`~ghz_jax.io.merge_results` joins
    their results files (docs/model.md §12.1).

    Args:
        spec: the whole ensemble's specification.
        process_index: this process, ``0 … process_count − 1``.
        process_count: the number of processes; must divide ``spec.runs``.

    Returns:
        ``spec`` with ``runs = spec.runs / process_count`` consecutive runs starting at
        ``first_run + process_index · runs``.

    Raises:
        ValueError: ``spec.runs`` is not a multiple of ``process_count``.
    """
    if spec.runs % process_count:
        raise ValueError(
            f"run.runs = {spec.runs}: must be a multiple of the {process_count} processes"
        )
    share = spec.runs // process_count
    return dataclasses.replace(spec, runs=share, first_run=spec.first_run + process_index * share)


def run_keys(spec: RunSpec) -> jax.Array:
    """``(runs, 2)`` uint32 per-run keys of a spec (docs/model.md §11).

    Run ``r`` gets ``fold_in(PRNGKey(seed), first_run + r)``."""
    return keys_for_runs(spec.seed, spec.first_run, spec.runs)
