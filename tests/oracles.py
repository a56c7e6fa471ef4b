"""Independent references for the tests: plain Python / NumPy loops written from the rules of
docs/model.md, not from the library. Nothing here imports ``ghz_jax``'s rule code: a tensor is
read only through its public fields (``elements``, ``tau_myr``, ``conversion``).

* :func:`moore_counts` — brute-force Moore neighbour counts, 2-D or 3-D (docs/model.md §1, §17).
* :func:`chebyshev_bfs` — graph distance through 8-connected cells.
* :func:`bfs_labels` — cluster labels by breadth-first flood fill, 2-D or 3-D.
* :func:`cell_distances_kpc` — distances between cell centres.
* :func:`competing_hazards` — one cell's category law for given slot hazards (§3 step 3).
* :func:`intrinsic_hazards`, :func:`cell_markov_matrix`, :func:`distribution_after`,
  :func:`stationary` — the per-step Markov chain of one isolated cell (intrinsic channels only,
  no neighbours) and its t-step and stationary distributions.
* :func:`joint_chain_census` — the exact expected census of a tiny lattice from the joint
  Markov chain of all its cells (forced colonization included), in float64, for a step of
  ``dt`` Myr (docs/model.md §18).
* :func:`joint_generator_census` — the same lattice's continuous-time chain (rates ``1/τ``),
  the limit ``dt → 0``.
"""

from __future__ import annotations

import itertools
import re
from collections import deque

import numpy as np

DT_MYR = 1.0  # one step (docs/model.md §1)
_ELEMENT = re.compile(r"^P_([0-3])([0-3])([0-4])$")


# --------------------------------------------------------------------------- lattices
def moore_counts(lattice: np.ndarray, state: int) -> np.ndarray:
    """Number of the surrounding cells in ``state``, of ``lattice``'s shape: the 8 of a 2-D
    box, the 26 of a 3-D one; cells beyond the box edge do not exist (no wrap)."""
    out = np.zeros(lattice.shape, int)
    offsets = [d for d in itertools.product((-1, 0, 1), repeat=lattice.ndim) if any(d)]
    for cell in np.ndindex(*lattice.shape):
        for d in offsets:
            other = tuple(c + o for c, o in zip(cell, d))
            if all(0 <= c < m for c, m in zip(other, lattice.shape)) and lattice[other] == state:
                out[cell] += 1
    return out


def chebyshev_bfs(active: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Graph distance from ``start`` through 8-connected ``active`` cells (−1: unreachable)."""
    dist = -np.ones(active.shape, int)
    dist[start] = 0
    q = deque([start])
    n_y, n_x = active.shape
    while q:
        y, x = q.popleft()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy, xx = y + dy, x + dx
                if 0 <= yy < n_y and 0 <= xx < n_x and active[yy, xx] and dist[yy, xx] < 0:
                    dist[yy, xx] = dist[y, x] + 1
                    q.append((yy, xx))
    return dist


def _flood(cells, neighbours_of, labels) -> int:
    """Breadth-first flood fill of ``labels`` (0: unlabelled) from every cell of ``cells``
    in order, over ``neighbours_of(cell)`` (the occupied, unlabelled-or-not neighbours);
    returns the number of clusters."""
    n = 0
    for start in cells:
        if labels[start]:
            continue
        n += 1
        labels[start] = n
        queue = deque([start])
        while queue:
            for v in neighbours_of(queue.popleft()):
                if not labels[v]:
                    labels[v] = n
                    queue.append(v)
    return n


def bfs_labels(mask: np.ndarray, connectivity: int) -> tuple[np.ndarray, int]:
    """Cluster labels (1..n, 0 outside ``mask``) by breadth-first flood fill: 4- or 8-connected
    on a 2-D mask, 6- or 26-connected on a 3-D one; returns ``(labels, n)``."""
    full = connectivity in (8, 26)  # the Moore neighbourhood, else face neighbours only
    steps = [d for d in itertools.product((-1, 0, 1), repeat=mask.ndim)
             if any(d) and (full or sum(map(abs, d)) == 1)]

    def neighbours_of(cell):
        for d in steps:
            v = tuple(c + o for c, o in zip(cell, d))
            if all(0 <= c < m for c, m in zip(v, mask.shape)) and mask[v]:
                yield v

    labels = np.zeros(mask.shape, dtype=int)
    return labels, _flood(zip(*np.nonzero(mask)), neighbours_of, labels)


def graph_bfs_labels(mask: np.ndarray, near) -> tuple[np.ndarray, int]:
    """:func:`bfs_labels` of a flat ``(N,)`` mask over the neighbour pairs ``near`` (a set of
    ``(a, b)``, e.g. :func:`polar_brute_neighbours`'), clusters numbered by their first cell."""
    adjacent = {}
    for a, b in near:
        if mask[a] and mask[b]:
            adjacent.setdefault(a, []).append(b)
    labels = np.zeros(mask.size, dtype=int)
    return labels, _flood(np.flatnonzero(mask), lambda c: adjacent.get(c, ()), labels)


def cell_distances_kpc(n: int, cell_kpc: float, cell: tuple[int, int]) -> np.ndarray:
    """``(n, n)`` distances (kpc) from the centre of ``cell`` = (row, column) to every cell
    centre of an ``n × n`` box of ``cell_kpc`` cells."""
    c = (np.arange(n) + 0.5) * cell_kpc
    return np.hypot(c[:, None] - c[cell[0]], c[None, :] - c[cell[1]])


# --------------------------------------------------------------------------- one cell
def competing_hazards(h) -> np.ndarray:
    """``(1 + S,)`` law of one step given slot hazards ``h`` ``(S,)`` (docs/model.md §3): stay
    with ``e^{−H}``, ``H = Σ h``; leave with ``1 − e^{−H}`` and then take slot ``c`` with
    ``h_c / H``. Infinite hazards (``p = 1``): leave surely, shared by the infinite slots."""
    h = np.asarray(h, dtype=np.float64)
    if np.any(np.isinf(h)):
        inf = np.isinf(h)
        return np.concatenate([[0.0], inf / inf.sum()])
    H = h.sum()
    if H == 0:
        return np.concatenate([[1.0], np.zeros_like(h)])
    return np.concatenate([[np.exp(-H)], -np.expm1(-H) * h / H])


def _hazard(tau_myr: float, conversion: str, dt: float = DT_MYR) -> float:
    """Per-step hazard ``−ln(1 − p)`` of a timescale for a step of ``dt`` Myr (docs/model.md
    §2–3, §18)."""
    if conversion == "exp":
        p = -np.expm1(-dt / tau_myr)
    elif conversion == "linear":
        p = min(dt / tau_myr, 1.0)
    else:
        raise ValueError(conversion)
    return np.inf if p >= 1.0 else -np.log1p(-p)


def element_hazards(tensor, dt: float = DT_MYR) -> np.ndarray:
    """``(4, 4, 5)`` per-step hazards ``h[i, j, k]`` of the tensor's mean timescales (k = 0
    intrinsic, k = 1..4 per neighbour in state k − 1) for a step of ``dt`` Myr; 0 where the
    element is absent."""
    return _per_element(tensor, lambda tau: _hazard(tau, tensor.conversion, dt))


def _per_element(tensor, value) -> np.ndarray:
    """``(4, 4, 5)`` ``value(τ)`` of each element ``P_ijk`` in use at ``[i, j, k]``; 0 elsewhere."""
    out = np.zeros((4, 4, 5))
    for name, tau in zip(tensor.elements, np.asarray(tensor.tau_myr, dtype=np.float64)):
        i, j, k = (int(c) for c in _ELEMENT.match(name).groups())
        out[i, j, k] = value(float(tau))
    return out


def intrinsic_hazards(tensor) -> np.ndarray:
    """``(4, 4)`` intrinsic (k = 0) per-step hazards ``h[i, j]`` of the mean timescales."""
    return element_hazards(tensor)[:, :, 0]


def _next_state_law(state: int, h_row: np.ndarray) -> np.ndarray:
    """``(4,)`` next-state law of a cell in ``state`` with hazards ``h_row[j]`` to each j."""
    targets = [j for j in range(4) if j != state]
    law = competing_hazards(h_row[targets])
    row = np.zeros(4)
    row[state] = law[0]
    row[targets] = law[1:]
    return row


def cell_markov_matrix(tensor) -> np.ndarray:
    """``(4, 4)`` one-step transition matrix of one isolated cell (intrinsic channels only,
    mean timescales): ``Q[i, j] = P(σ_{t+1} = j | σ_t = i)``."""
    h = intrinsic_hazards(tensor)
    return np.stack([_next_state_law(i, h[i]) for i in range(4)])


def distribution_after(Q: np.ndarray, t: int, p0=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """Distribution after ``t`` steps from ``p0`` (default: σ = 0): ``p0 · Q^t``."""
    return np.asarray(p0, dtype=np.float64) @ np.linalg.matrix_power(Q, t)


def stationary(Q: np.ndarray) -> np.ndarray:
    """Stationary distribution ``π = π Q`` (the eigenvector of eigenvalue 1, normalised)."""
    w, v = np.linalg.eig(Q.T)
    pi = np.real(v[:, np.argmin(np.abs(w - 1.0))])
    return pi / pi.sum()


def polar_brute_neighbours(geometry, step: int, dt_myr: float = 1.0, radius: float = np.sqrt(3.25)):
    """``(near, ambiguous)``: the pairs ``{(a, b)}`` of cells of a polar lattice whose true
    centres (float64) lie within ``radius`` ring widths at ``step`` (docs/model.md §19.1:
    neighbours at ``√3.25``; a GRB footprint at its radius, inclusive), and the pairs within
    ``1e-6`` of the threshold (where float64 rounding may decide). Candidates from a k-d tree
    of all centres, distances computed directly."""
    from scipy.spatial import cKDTree

    xy = geometry.positions_kpc(step, dt_myr) / geometry.cell_kpc
    pairs = cKDTree(xy).query_pairs(radius + 1e-3, output_type="ndarray")
    d2 = ((xy[pairs[:, 0]] - xy[pairs[:, 1]]) ** 2).sum(-1)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    d2 = np.concatenate([d2, d2])
    near = {tuple(p) for p in both[d2 < radius**2]}
    return near, {tuple(p) for p in both[np.abs(d2 - radius**2) < 1e-6]}


# --------------------------------------------------------------------------- tiny lattice
def _joint_configurations(active: np.ndarray, neighbours=None):
    """``(configs, neighbours, counts)`` of the joint chain of a tiny box's active cells:
    every configuration (index = base-4 number, cell 0 first), each cell's active Moore
    neighbours (2-D or 3-D; or the lists ``neighbours`` given, e.g. a polar lattice's) and
    each configuration's census."""
    cells = list(zip(*np.nonzero(active)))
    V = len(cells)
    if 4**V > 4096:
        raise ValueError(f"4^{V} configurations is too many for the oracle")
    if neighbours is None:
        neighbours = [[b for b, cb in enumerate(cells)
                       if b != a and max(abs(int(p) - int(q)) for p, q in zip(cb, ca)) == 1]
                      for a, ca in enumerate(cells)]
    configs = list(itertools.product(range(4), repeat=V))
    counts = np.array([np.bincount(c, minlength=4) for c in configs], dtype=np.float64)
    return configs, neighbours, counts


def _cell_rates(h: np.ndarray, config, neighbours, a: int) -> np.ndarray:
    """``(4,)`` hazards ``h[i, j, 0] + Σ_k n_{k−1} h[i, j, k]`` of cell ``a`` in ``config``."""
    i = config[a]
    n = np.bincount([config[b] for b in neighbours[a]], minlength=4)
    forced = [n[k] * h[i, :, k + 1] for k in range(4) if n[k]]  # (no 0 · inf)
    return h[i, :, 0] + np.sum(forced, axis=0) if forced else h[i, :, 0]


def joint_chain_census(active: np.ndarray, tensor, n_steps: int, dt: float = DT_MYR,
                       neighbours=None) -> np.ndarray:
    """``(n_steps + 1, 4)`` exact expected census ``E[M_σ(t)]`` of the active cells of a tiny
    box, every cell starting in σ = 0, from the joint chain of all ``4^V0`` configurations,
    with steps of ``dt`` Myr (docs/model.md §18).

    Each step every cell moves independently given the configuration, by
    :func:`competing_hazards` with hazards ``h[i, j, 0] + Σ_k n_{k−1} h[i, j, k]``, ``n_s`` the
    number of active Moore neighbours in state ``s`` (docs/model.md §3 step 2; 2-D or 3-D
    ``active``; or the fixed lists ``neighbours``). Valid without
    resets, with mean timescales (spread "none") and every cell habitable from t = 0."""
    configs, neighbours, counts = _joint_configurations(active, neighbours)
    h = element_hazards(tensor, dt)
    Q = np.zeros((len(configs), len(configs)))
    for s, config in enumerate(configs):
        joint = np.ones(1)
        for a in range(len(config)):
            joint = np.outer(joint, _next_state_law(config[a], _cell_rates(h, config, neighbours, a))).ravel()
        Q[s] = joint
    p = np.zeros(len(configs))
    p[0] = 1.0
    census = [p @ counts]
    for _ in range(n_steps):
        p = p @ Q
        census.append(p @ counts)
    return np.array(census)


def joint_generator_census(active: np.ndarray, tensor, times_myr, neighbours=None) -> np.ndarray:
    """``(len(times_myr), 4)`` expected census of the same tiny box in continuous time: the
    limit ``dt → 0`` of :func:`joint_chain_census`, in which each cell leaves ``i`` for ``j``
    at the rate ``1/τ_ij0 + Σ_k n_{k−1}/τ_ijk`` per Myr (both conversions of §2 tend to it) and
    no two cells move at once. ``p(t) = p(0)·exp(G t)`` by ``scipy.linalg.expm``."""
    from scipy.linalg import expm

    configs, neighbours, counts = _joint_configurations(active, neighbours)
    index = {c: s for s, c in enumerate(configs)}
    rate = _per_element(tensor, lambda tau: 1.0 / tau)
    G = np.zeros((len(configs), len(configs)))
    for s, config in enumerate(configs):
        for a in range(len(config)):
            for j, r in enumerate(_cell_rates(rate, config, neighbours, a)):
                if j != config[a] and r > 0:
                    G[s, index[config[:a] + (j,) + config[a + 1:]]] += r
        G[s, s] = -G[s].sum()
    p0 = np.zeros(len(configs))
    p0[0] = 1.0
    return np.array([p0 @ expm(G * t) @ counts for t in times_myr])
