"""One differentiable history of any kernel's :class:`~ghz_jax.kernels.Model`.

Used by the inference layer (docs/model.md §13)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model import N_STATES, TransitionTensor
from ._base import Model


def rollout(model: Model, tensor: TransitionTensor, run_key, n_steps: int, *, state=None,
            t0: int = 0, chunk: int | None = None, grad_from: int | None = None,
            reattach=None):
    """One history of ``n_steps`` steps of one run, differentiable in the tensor.

    The census is the kernel's ``census_fn`` (a float, differentiable ``Σ x`` for the relaxed
    kernel), so gradients flow through it.

    **Warm start** (``grad_from``, docs/model.md §10.3): the steps before epoch ``grad_from``
    (and ``init_fn``) run on ``stop_gradient(tensor)``, so a forward-mode tangent or a reverse
    pass pays only for the later steps; the values are bit for bit those of the full history.
    At ``grad_from`` the state passes through ``reattach(state, tensor)``
    (:meth:`~ghz_jax.kernels.RelaxedKernel.reattach`), which makes the hazards drawn before
    it differentiable again. The derivative is then the full history's whenever the
    parameters have no effect on the lattice before ``grad_from``: e.g. colonization and TC
    lifetimes (``P_134``, ``P_234``, ``P_310``) before the first TC, which the returned census
    shows (``census[:grad_from - t0 + 1, 3] == 0``). Otherwise it omits the earlier steps'
    share (a bias, measured against the exact chain in docs/model.md §10.3).

    Args:
        model: the kernel's run functions (:meth:`~ghz_jax.kernels.Kernel.model`).
        tensor: the transition tensor (may be traced).
        run_key: the run's ``(2,)`` uint32 key (docs/model.md §11).
        n_steps: the number of steps (Myr), static.
        state: the state to start from (default ``model.init_fn(run_key, tensor)``).
        t0: the step of ``state``.
        chunk: if given, the steps run as a scan over chunks of ``chunk`` steps, each under
            ``jax.checkpoint``, so reverse-mode memory holds one state per chunk plus one
            chunk's residuals (choose ``chunk ≈ √n_steps``); forward mode needs no
            checkpointing. With ``grad_from``, it applies to the steps from there on.
        grad_from: the first epoch whose step carries derivatives (default: all).
        reattach: ``(state, tensor) → state`` applied at ``grad_from`` (default: none, so
            the hazards drawn before it get no derivative).

    Returns:
        ``(final state, census)``, census ``(n_steps + 1, 4)`` float32, row ``t`` the census
        after ``t`` steps from ``t0``.
    """
    if grad_from is not None and grad_from > t0:
        frozen = jax.lax.stop_gradient(tensor)
        n1 = min(grad_from - t0, n_steps)
        state, head = rollout(model, frozen, run_key, n1, state=state, t0=t0)
        if reattach is not None:
            state = reattach(state, tensor)
        if n1 == n_steps:
            return state, head
        state, tail = rollout(model, tensor, run_key, n_steps - n1, state=state, t0=t0 + n1,
                              chunk=chunk)
        return state, jnp.concatenate([head, tail[1:]])
    if state is None:
        state = model.init_fn(run_key, tensor)

    def body(s, t):
        s = model.step_fn(s, t, run_key, tensor)
        return s, model.census_fn(s).astype(jnp.float32)

    def run(s, t_start, length):
        return jax.lax.scan(body, s, t_start + jnp.arange(length))

    first = model.census_fn(state).astype(jnp.float32)[None]
    if chunk is None or chunk >= n_steps:
        state, cen = run(state, t0, n_steps)
        return state, jnp.concatenate([first, cen])
    n_chunks, rest = divmod(n_steps, chunk)
    chunk_fn = jax.checkpoint(lambda s, t_start: run(s, t_start, chunk))
    state, cen = jax.lax.scan(chunk_fn, state, t0 + chunk * jnp.arange(n_chunks))
    parts = [first, cen.reshape(-1, N_STATES)]
    if rest:
        state, tail = run(state, t0 + n_chunks * chunk, rest)
        parts.append(tail)
    return state, jnp.concatenate(parts)
