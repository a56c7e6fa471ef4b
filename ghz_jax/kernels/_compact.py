"""Compaction of flagged cells into fixed-size rounds (docs/model.md §10.2): bit-packed flags,
the flat indices of a range of their ranks, and a loop over rounds whose trip count follows the
flags. The clock kernel's event cells and forcing cells go through it, so its work follows the
events, not the lattice."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

#: Up to this many words, :func:`select` compares every rank with every word at once.
COMPARE_ALL_WORDS = 256


def pack(flags: jax.Array):
    """Bit-pack flat flags into 32-bit words; returns ``(words, popcounts, cumulative)``."""
    n = flags.size
    W = -(-n // 32)
    bits = jnp.pad(flags.ravel(), (0, W * 32 - n)).reshape(W, 32).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=1, dtype=jnp.uint32)
    pc = lax.population_count(words).astype(jnp.int32)
    return words, pc, jnp.cumsum(pc)


def select(packed, first, size: int, n: int):
    """Flat indices of the set flags of rank ``first .. first + size − 1`` from :func:`pack`.

    Ranks are 0-based, in index order; the result is padded with ``n`` (the number of flags).

    A search of the cumulative popcount, then a binary search over the bits of one word: far
    cheaper on CPU than ``jnp.nonzero`` over the whole lattice. Over a few words (a round's
    flags, not the lattice's) the search compares every rank with every word in one pass,
    instead of a loop of ``log2(words)`` passes."""
    words, pc, cum = packed
    q = first + jnp.arange(1, size + 1, dtype=jnp.int32)  # 1-based ranks wanted
    method = "compare_all" if words.size <= COMPARE_ALL_WORDS else "scan"
    w = jnp.minimum(jnp.searchsorted(cum, q, side="left", method=method), words.size - 1)
    rank = q - (cum[w] - pc[w])
    word, pos = words[w], jnp.zeros_like(q)
    for width in (16, 8, 4, 2, 1):
        low = lax.population_count(word & jnp.uint32((1 << width) - 1)).astype(jnp.int32)
        up = rank > low
        rank = jnp.where(up, rank - low, rank)
        word = jnp.where(up, word >> width, word)
        pos = jnp.where(up, pos + width, pos)
    return jnp.where(q <= cum[-1], w * 32 + pos, n)


def in_rounds(total, big: int, body, carry, tiers: int = 2):
    """``body(first, size, carry)`` over the ranks ``[0, max(total))``, in rounds.

    ``total``: (B,) event or forcing cells per member. Rounds of ``big`` while a full one is
    left, then of ``big / 4`` (and with ``tiers = 3`` of ``big / 16`` for the rest). A round
    costs in proportion to its buffer, so a step pays for fewer than ``big / 4`` (``big / 16``)
    empty slots (one size for every step was up to 1.4x slower, at R = 100)."""
    done, size = 0, big
    for tier in range(tiers):
        last = tier == tiers - 1
        rest = jnp.max(total) - done
        n = (rest + size - 1) // size if last else rest // size
        carry = lax.fori_loop(0, n, lambda r, c, d=done, k=size: body(d + r * k, k, c), carry)
        done, size = done + n * size, max(size // 4, 1)
    return carry
