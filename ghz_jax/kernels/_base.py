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

from ..model import Galaxy, Layout, Resets, TensorStructure


class Model(NamedTuple):
    """The pure functions of one run, built by :meth:`Kernel.model`.

    * ``init_fn(run_key, tensor) → state`` at t = 0;
    * ``step_fn(state, t, run_key, tensor) → state`` from step ``t`` to ``t + 1``;
    * ``batch_step_fn(states, t, run_keys, tensors)``: ``step_fn`` over a leading batch axis
      of every argument but ``t`` (``vmap``, or a kernel's own batched loops);
    * ``census_fn(state) → (4,)`` ``M_σ`` of the GHZ: float and differentiable for the
      relaxed kernel;
    * ``counts_fn(state) → (4,)`` int32 ``M_σ`` of the GHZ in the hard lattice;
    * ``cells_fn(state)``: the fields ``lattice`` ``(n, n)`` uint8 and ``entered`` ``(n, n)``
      int32 of the hard state, for snapshots and :func:`ghz_jax.model.tc_age`;
    * ``layout``: the static channel layout of the tensor's structure;
    * ``outer_counts_fn(state) → (4,)`` int32 ``M_σ`` of the active cells outside the GHZ on
      a colonizable disk (docs/model.md §16), ``None`` without one."""

    init_fn: Callable
    step_fn: Callable
    batch_step_fn: Callable
    census_fn: Callable
    counts_fn: Callable
    cells_fn: Callable
    layout: Layout
    outer_counts_fn: Callable | None = None


class Kernel(eqx.Module):
    """A sampler of the rule of docs/model.md §3 (abstract).

    Subclasses set ``name`` (the configuration's ``run.kernel``) and ``state_type`` (the typed
    per-run state, a NamedTuple whose fields document their shapes), and implement
    :meth:`model` and :meth:`bytes_per_cell`."""

    name: ClassVar[str]
    state_type: ClassVar[type]

    @abc.abstractmethod
    def model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        """The run functions for a setting.

        Args:
            galaxy: the lattice, time axis and onsets (docs/model.md §1, §4).
            resets: the reset events (docs/model.md §5).
            structure: a tensor or its :class:`~ghz_jax.model.TensorStructure` (elements,
                spread, conversion): all the programs depend on statically.

        Returns:
            The :class:`~ghz_jax.kernels.Model` of one run.
        """

    def result_key(self) -> str:
        """What of this kernel determines a run's result; checkpoints are matched against it.

        Options such as buffer sizes do not enter."""
        return self.name

    @abc.abstractmethod
    def bytes_per_cell(self, structure: TensorStructure) -> tuple[int, int]:
        """``(state, step temporaries)``: bytes per lattice cell, for the memory estimate.

        Those of one run's carried state and of one step's temporaries, given a tensor or its
        :class:`~ghz_jax.model.TensorStructure` (its slots, spread and waiting reading)."""
