"""The interface every sampler of the rule implements (docs/model.md §10).

A kernel is a small immutable options object (an ``equinox.Module``), passed to
:func:`~ghz_jax.ensemble.simulate` and to the inference drivers the way optimistix passes a
solver to ``root_find``. For one setting (Galaxy, resets and the tensor's static structure) its
:meth:`Kernel.model` builds a :class:`Model`: the pure functions of one run (jax-md's
``init_fn``/``step_fn`` style), which the ensemble driver scans, maps, vmaps and shards.
The tensor itself is an argument of those functions, so it can be traced, batched and
differentiated. Strings name kernels only at the edges (configuration, CLI): see
:func:`~ghz_jax.kernels.as_kernel`."""

from __future__ import annotations

import abc
from typing import Callable, ClassVar, NamedTuple

import equinox as eqx
import jax

from ..model import Galaxy, Layout, Resets, TensorStructure


class Model(NamedTuple):
    """The pure functions of one run, built by :meth:`Kernel.model`.

    * ``init_fn(run_key, tensor) → state`` at t = 0;
    * ``step_fn(state, t, run_key, tensor) → state`` from Myr ``t`` to ``t + 1`` (one step, or
      the ``k`` steps of ``dt = 1/k`` Myr: :func:`in_myr`);
    * ``batch_step_fn(states, t, run_keys, tensors)``: ``step_fn`` over a leading batch axis
      of every argument but ``t`` (``vmap``, or a kernel's own batched loops);
    * ``census_fn(state) → (4,)`` ``M_σ`` of the GHZ: float and differentiable for the
      relaxed kernel;
    * ``counts_fn(state) → (4,)`` int32 ``M_σ`` of the GHZ in the hard lattice;
    * ``cells_fn(state)``: the fields ``lattice`` ``(n, n)`` uint8 and ``entered`` ``(n, n)``
      int32 (Myr) of the hard state, for snapshots and :func:`ghz_jax.model.tc_age`;
    * ``layout``: the static channel layout of the tensor's structure;
    * ``outer_counts_fn(state) → (4,)`` int32 ``M_σ`` of the active cells outside the GHZ on
      a colonizable disk (docs/model.md §16), ``None`` without one;
    * ``counters_fn(states) → {name: int32 array}``: a kernel's own bookkeeping counts (e.g.
      the event kernel's steps taken by its dense path), over the states' leading batch axes;
      ``None`` for kernels that keep none. Recorded in a run's metadata (``kernel_counters``)."""

    init_fn: Callable
    step_fn: Callable
    batch_step_fn: Callable
    census_fn: Callable
    counts_fn: Callable
    cells_fn: Callable
    layout: Layout
    outer_counts_fn: Callable | None = None
    counters_fn: Callable | None = None


class Kernel(eqx.Module):
    """A sampler of the rule of docs/model.md §3 (abstract).

    Subclasses set ``name`` (the configuration's ``run.kernel``) and ``state_type`` (the typed
    per-run state, a NamedTuple whose fields document their shapes), and implement
    :meth:`step_model` (one step of ``galaxy.dt_myr``) and :meth:`bytes_per_cell`."""

    name: ClassVar[str]
    state_type: ClassVar[type]

    def model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        """The run functions for a setting, on the Myr axis whatever ``galaxy.dt_myr``.

        Args:
            galaxy: the lattice, time axis and onsets (docs/model.md §1, §4, §18).
            resets: the reset events (docs/model.md §5).
            structure: a tensor or its :class:`~ghz_jax.model.TensorStructure` (elements,
                spread, conversion): all the programs depend on statically.

        Returns:
            The :class:`~ghz_jax.kernels.Model` of one run: :meth:`step_model`'s, through
            :func:`in_myr` when ``dt < 1 Myr``.
        """
        return in_myr(self.step_model(galaxy, resets, structure), galaxy.substeps)

    @abc.abstractmethod
    def step_model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        """:meth:`model` in the kernel's own steps of ``galaxy.dt_myr``: its ``step_fn``
        advances one step ``t`` (of ``n_steps``), and its functions read the tensor in steps
        (:meth:`~ghz_jax.model.TransitionTensor.in_steps`)."""

    def result_key(self) -> str:
        """What of this kernel determines a run's result; checkpoints are matched against it.

        Options such as buffer sizes do not enter."""
        return self.name

    @abc.abstractmethod
    def bytes_per_cell(self, structure: TensorStructure) -> tuple[int, int]:
        """``(state, step temporaries)``: bytes per lattice cell, for the memory estimate.

        Those of one run's carried state and of one step's temporaries, given a tensor or its
        :class:`~ghz_jax.model.TensorStructure` (its slots, spread and waiting reading)."""


# ----------------------------------------------------------------------------- finer steps
#: Fields of a kernel's cells (and of their ``record``) that hold a step index.
_STEP_FIELDS, _RECORD_STEP_FIELDS = ("entered", "t_hab"), ("prev_entered", "tc_left")


def _in_myr(steps, k: int):
    """Step indices of ``dt = 1/k`` Myr → the Myr in which they fall, counted as a transition
    of step ``t`` is at ``t + 1`` (ceil): a 1-Myr run's convention. Sentinels stay beyond
    every history (``n_steps + 1`` → ``t_now + 1``)."""
    return -((-steps) // k)


def in_myr(model: Model, k: int) -> Model:
    """A kernel's :class:`Model` in steps of ``1/k`` Myr → the same run on the Myr axis
    (docs/model.md §18): ``step_fn(state, t)`` takes the ``k`` steps ``k·t … k·t + k − 1`` of
    Myr ``t`` (keys ``step_key(run_key, k·t + j)``), every function reads the tensor in steps
    (:meth:`~ghz_jax.model.TransitionTensor.in_steps`) and ``cells_fn`` reports the entry
    steps, onsets and record in Myr. ``k = 1`` returns ``model`` itself (bit for bit)."""
    if k == 1:
        return model

    def advance(step, state, t, keys, tensor):
        tensor = tensor.in_steps(k)
        return jax.lax.fori_loop(0, k, lambda j, s: step(s, k * t + j, keys, tensor), state)

    def cells_fn(state):
        cells = model.cells_fn(state)
        new = {f: _in_myr(getattr(cells, f), k) for f in _STEP_FIELDS}
        record = getattr(cells, "record", None)
        if record is not None:
            new["record"] = record._replace(
                **{f: _in_myr(getattr(record, f), k) for f in _RECORD_STEP_FIELDS})
        return cells._replace(**new)

    return model._replace(
        init_fn=lambda run_key, tensor: model.init_fn(run_key, tensor.in_steps(k)),
        step_fn=lambda *a: advance(model.step_fn, *a),
        batch_step_fn=lambda *a: advance(model.batch_step_fn, *a),
        cells_fn=cells_fn)
