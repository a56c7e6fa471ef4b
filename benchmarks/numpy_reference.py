"""A plain NumPy implementation of the GHZ automaton: the baseline of the benchmarks.

This is the program a researcher would write without JAX: whole-array NumPy operations on
the ``(n, n)`` box, one ``np.random.Generator(PCG64)`` per run, runs one after another, no
Python loop over cells. It follows docs/model.md §1–5 directly:

* §1 lattice: ``uint8`` states, ``INERT`` outside the annulus; synchronous update.
* §2 spreads: spread ``"entry"`` (each cell draws τ ~ U[τ − δτ, τ + δτ], clipped below at dt,
  when it enters the state an element leaves from) or ``"none"`` (the means).
* §3 one step: Moore counts by 8 shifted slices of a zero-padded boolean array; forced
  hazard ``n · h`` (``h = −ln(1 − p)``), competing hazards with one uniform per cell.
* §4 onset: ``t_hab`` drawn once per cell from the planet formation rate.
* §5 resets: SN and GRB events as Poisson processes, centres uniform over the active cells,
  footprints one cell / a disc; a hit applies ``P[i, :, 5]`` and nothing else.

Inputs that are plain NumPy in ghz_jax are reused rather than re-derived (the annulus mask,
``Galaxy.pfr``, ``Galaxy.sfr_ratio``, ``Galaxy.p_ever_habitable``, ``resets.disc_offsets``,
the tensor's timescales and reset response); the step itself is independent of ghz_jax.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ghz_jax.model import INERT, Galaxy
from ghz_jax.model import Resets, disc_offsets
from ghz_jax.model import DT_MYR, N_STATES, TransitionTensor, parse_element

#: The 8 Moore offsets (dy, dx).
MOORE = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0))


def moore_counts(is_state: np.ndarray) -> np.ndarray:
    """``(n, n)`` uint8 number of Moore neighbours for which ``is_state`` (``(n, n)`` bool)
    holds; cells beyond the box edge count as False (docs/model.md §1)."""
    n_y, n_x = is_state.shape
    pad = np.pad(is_state, 1)
    out = np.zeros(is_state.shape, np.uint8)
    for dy, dx in MOORE:
        out += pad[1 + dy : 1 + dy + n_y, 1 + dx : 1 + dx + n_x]
    return out


@dataclass
class NumpyState:
    """One run's state, updated in place by :meth:`NumpyModel.step`.

    ``lattice`` (n, n) uint8 σ in 0..3, ``INERT`` outside the annulus; ``hz`` (E, n, n)
    float32 per-unit hazard (per Myr) of each tensor element for each cell, drawn when the
    cell entered that element's source state; ``entered`` (n, n) int32 step of the cell's
    last change (TC age = t − entered); ``t_hab`` (n, n) int32 onset step (t_now + 1: never)."""

    lattice: np.ndarray
    hz: np.ndarray
    entered: np.ndarray
    t_hab: np.ndarray


class NumpyModel:
    """The automaton of one ``(galaxy, resets, tensor)`` in NumPy.

    ``tensor`` must be a single point (not a stacked batch) with spread ``"entry"`` or
    ``"none"``; ``resets.correlated`` must be True (the model's default). Use
    :meth:`init` and :meth:`step`, or :meth:`run` for whole histories."""

    def __init__(self, galaxy: Galaxy, resets: Resets, tensor: TransitionTensor):
        if np.ndim(tensor.tau_myr) != 1:
            raise ValueError("NumpyModel: pass one tensor point, not a stacked batch")
        if tensor.spread not in ("entry", "none"):
            raise ValueError(f"NumpyModel: spread {tensor.spread!r} not implemented ('entry', 'none')")
        if not resets.correlated:
            raise ValueError("NumpyModel: only correlated reset events are implemented")
        geo = galaxy.geometry
        self.galaxy, self.n, self.V0 = galaxy, geo.n, geo.V0
        self.active = geo.active
        self.active_index = geo.active_index.astype(np.int64)
        ijk = np.array([parse_element(e) for e in tensor.elements], np.int64).reshape(-1, 3)
        self.source, self.target, self.kind = ijk.T  # (E,) each: i, j, k of P_ijk
        self.sources = sorted(set(self.source.tolist()))
        self.tau = np.asarray(tensor.tau_myr, np.float32)
        self.dtau = np.asarray(tensor.dtau_myr, np.float32)
        self.spread, self.conversion = tensor.spread, tensor.conversion
        self.counted = sorted({int(k) - 1 for k in self.kind if k > 0})
        # P[i, :, 5] with "stay" filled in, as a cumulative table for inverse-CDF draws.
        self.reset_cdf = np.cumsum(np.asarray(tensor.reset_matrix(), np.float64), axis=1)
        self.pfr_cdf = np.cumsum(galaxy.pfr())
        self.p_ever = galaxy.p_ever_habitable()
        self.sfr_ratio = galaxy.sfr_ratio()
        disc = disc_offsets(resets.grb_radius_kpc * geo.cells_per_kpc)
        m = disc.shape[0] // 2
        self.disc_dy, self.disc_dx = (a - m for a in np.nonzero(disc))
        self.lam_sn = resets.sn_rate * self.V0  # expected events per step today
        self.lam_grb = resets.grb_rate * self.V0 / disc.sum()

    # ------------------------------------------------------------------ inputs
    def hazard(self, u: np.ndarray | None = None) -> np.ndarray:
        """Per-unit hazards, per Myr, of every element: ``(E, ...)`` from uniforms ``u`` of
        that shape (spread ``"entry"``: τ ~ U[τ − δτ, τ + δτ] clipped below at dt), or the
        ``(E,)`` means for ``u = None``. ``exp``: ``h = dt/τ``; ``linear``:
        ``h = −ln(1 − dt/τ)`` (docs/model.md §2)."""
        tau = self.tau
        if u is not None:
            tau, dtau = (a.reshape((-1,) + (1,) * (u.ndim - 1)) for a in (self.tau, self.dtau))
            tau = np.maximum(tau + dtau * (2.0 * u - 1.0), np.float32(DT_MYR))
        x = np.float32(DT_MYR) / tau
        return x if self.conversion == "exp" else -np.log1p(-np.minimum(x, np.float32(1.0)))

    def hits(self, rng: np.random.Generator, t: int) -> np.ndarray:
        """Flat box indices of the active cells hit by reset events in step ``t``, repeats
        allowed (docs/model.md §5): Poisson numbers of SN and GRB centres, uniform over the active
        cells, rates ∝ SFR(a(t)) / SFR(0)."""
        n = self.n
        ratio = self.sfr_ratio[t]
        sn = self.active_index[rng.integers(0, self.V0, rng.poisson(self.lam_sn * ratio))]
        grb = self.active_index[rng.integers(0, self.V0, rng.poisson(self.lam_grb * ratio))]
        y = grb[:, None] // n + self.disc_dy
        x = grb[:, None] % n + self.disc_dx
        flat = (y * n + x)[(y >= 0) & (y < n) & (x >= 0) & (x < n)]
        return np.concatenate([sn, flat[self.active.ravel()[flat]]])

    # ------------------------------------------------------------------ dynamics
    def init(self, rng: np.random.Generator) -> NumpyState:
        """The state at t = 0: every active cell in σ = 0 (§1), onsets drawn from the PFR (§4)."""
        g, shape = self.galaxy, self.active.shape
        lattice = np.where(self.active, 0, INERT).astype(np.uint8)
        E = len(self.tau)
        if self.spread == "entry":
            hz = self.hazard(rng.random((E,) + shape, dtype=np.float32))
        else:
            hz = np.broadcast_to(self.hazard()[:, None, None], (E,) + shape).copy()
        u_time, u_ever = rng.random((2,) + shape)
        t_hab = np.searchsorted(self.pfr_cdf, u_time * self.pfr_cdf[-1], side="right")
        t_hab = np.minimum(t_hab, g.t_now)
        if g.habitability.onset == "immediate":
            t_hab[:] = 0
        t_hab = np.where(u_ever < self.p_ever, t_hab, g.t_now + 1).astype(np.int32)
        return NumpyState(lattice, hz, np.zeros(shape, np.int32), t_hab)

    def step(self, st: NumpyState, t: int, rng: np.random.Generator) -> None:
        """Advance ``st`` in place from step ``t`` to ``t + 1`` (docs/model.md §3)."""
        lat = st.lattice
        counts = {s: moore_counts(lat == s) for s in self.counted}
        habitable = t >= st.t_hab  # §3 step 4: before its onset a cell has no channel at all
        in_state = {i: (lat == i) & habitable for i in self.sources}
        E = len(self.tau)
        h = np.zeros((E,) + lat.shape, np.float32)
        # p = 1 is a legitimate input: its hazard n·h overflows to inf, which is meant.
        with np.errstate(over="ignore"):
            for e in range(E):
                k = self.kind[e]
                rate = st.hz[e] if k == 0 else st.hz[e] * counts[k - 1]  # −ln(1−p)^n = n·h
                np.copyto(h[e], rate, where=in_state[int(self.source[e])])
        H = h.sum(axis=0)
        u = rng.random(lat.shape, dtype=np.float32)  # the one uniform per cell per step
        q = -np.expm1(-H)
        moved = np.flatnonzero(u < q)
        new = lat.copy()
        if moved.size:
            # Given that the cell leaves, u / q is uniform on [0, 1): scaled to [0, H) it picks
            # channel c with probability h_c / H; the clamp keeps rounding off zero channels.
            cum = np.cumsum(h.reshape(E, -1)[:, moved], axis=0)
            w = np.minimum(u.ravel()[moved] / q.ravel()[moved] * cum[-1], np.nextafter(cum[-1], 0))
            new.ravel()[moved] = self.target[np.sum(cum[:-1] <= w, axis=0)]
        hit = self.hits(rng, t)
        if hit.size:
            # §3 step 1: a hit overrides the regular channels, so the cell's u is free here.
            cdf = self.reset_cdf[lat.ravel()[hit]]
            new.ravel()[hit] = np.sum(cdf[:, :-1] <= u.ravel()[hit, None], axis=1)
        changed = np.flatnonzero(new != lat)
        st.entered.ravel()[changed] = t + 1
        if self.spread == "entry" and changed.size:
            # Redraw every element's τ for the cells that changed: those leaving the new state
            # get their fresh sojourn draw; the others are redrawn again on entering theirs.
            u_new = rng.random((E, changed.size), dtype=np.float32)
            st.hz.reshape(E, -1)[:, changed] = self.hazard(u_new)
        st.lattice = new

    @staticmethod
    def census(st: NumpyState) -> np.ndarray:
        """``(4,)`` int64 ``M_σ``: active cells in each state (docs/model.md §6)."""
        return np.bincount(st.lattice.ravel(), minlength=INERT + 1)[:N_STATES]

    def run(self, seed: int, runs: int, t_end: int | None = None) -> np.ndarray:
        """``(runs, t_end + 1, 4)`` census of ``runs`` histories from t = 0 to ``t_end``
        (default ``t_now``); run ``r`` uses ``Generator(PCG64(SeedSequence([seed, r])))``."""
        t_end = self.galaxy.t_now if t_end is None else t_end
        out = np.zeros((runs, t_end + 1, N_STATES), np.int64)
        for r in range(runs):
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, r])))
            st = self.init(rng)
            out[r, 0] = self.census(st)
            for t in range(t_end):
                self.step(st, t, rng)
                out[r, t + 1] = self.census(st)
        return out
