"""What the benchmark measures: one :class:`Config` per (kernel, lattice, batch) combination."""

from __future__ import annotations

from dataclasses import asdict, dataclass

KERNELS = ("clock", "event", "exact", "numpy", "relaxed", "relaxed_jvp")
#: The relaxed (differentiable) step, ghz_jax.kernels.RelaxedKernel: its forward pass, and the forward pass
#: with one forward-mode tangent (d/d log τ of every timescale), the cost of a gradient.
RELAXED = ("relaxed", "relaxed_jvp")
#: ghz_jax kernels whose cost depends on the lattice contents (events are compacted), so
#: they are timed from a state advanced to a realistic epoch; the others are dense programs.
EPOCH_DEPENDENT = ("clock", "event")

#: (points, runs, CPU devices) batches per lattice size R (cells per kpc) for each ghz_jax
#: kernel. The NumPy baseline is always one run: it loops over runs, so its throughput does not
#: depend on their number. Two devices split the runs over the two cores, as ``ghz-jax run``
#: does (``ghz_jax.ensemble.run_mesh``).
_FULL = {25: [(1, 1, 1), (1, 4, 1), (1, 4, 2), (1, 16, 1), (4, 1, 1), (4, 4, 1)],
         50: [(1, 1, 1), (1, 4, 1), (1, 4, 2), (1, 16, 1)],
         100: [(1, 1, 1), (1, 4, 1), (1, 4, 2)], 200: [(1, 1, 1)]}
_DENSE = {R: [b for b in batches if b[2] == 1] for R, batches in _FULL.items()}
_ONE = {R: [(1, 1, 1)] for R in (25, 50, 100)}
FULL = {"clock": _FULL, "event": {R: [(1, 1, 1), (1, 4, 2)] for R in (25, 50, 100)} | {200: [(1, 1, 1)]},
        "exact": _DENSE, "relaxed": _ONE, "relaxed_jvp": _ONE}
QUICK = {"clock": {25: [(1, 1, 1), (1, 4, 1), (1, 4, 2)], 50: [(1, 1, 1)]},
         "exact": {25: [(1, 1, 1)], 50: [(1, 1, 1)]}, "relaxed": {25: [(1, 1, 1)]}}


@dataclass(frozen=True)
class Config:
    """One measurement.

    ``kernel``: ``"clock"``, ``"exact"`` (ghz_jax) or ``"numpy"`` (the baseline);
    ``cells_per_kpc``: lattice resolution R (box of ``20 R × 20 R`` cells); ``points``: tensor
    points in the batch; ``runs``: Monte Carlo runs per point; ``t0``: step the kernel's own
    state is advanced to (from t = 0) before timing; ``steps``: steps per timed block;
    ``repeats``: timed blocks (the median is reported); ``seed``: base seed; ``devices``: JAX
    CPU devices the runs are split over."""

    kernel: str
    cells_per_kpc: int
    points: int
    runs: int
    t0: int
    steps: int
    repeats: int
    seed: int = 0
    devices: int = 1

    def label(self) -> str:
        return (f"{self.kernel} R={self.cells_per_kpc} points={self.points} runs={self.runs} "
                f"devices={self.devices}")

    def to_dict(self) -> dict:
        return asdict(self)


def plan(*, quick: bool, sizes, kernels, t0: int, dense_t0: int, steps: int, repeats: int,
         seed: int = 0, single: bool = False) -> list[Config]:
    """The configurations to measure, NumPy first at each size (its figure is the reference of
    that size's ratios). ``t0`` applies to :data:`EPOCH_DEPENDENT` kernels, ``dense_t0`` to
    the others; ``sizes`` restricts the lattice sizes of the chosen table; ``single`` keeps
    one run of one point only."""
    table = QUICK if quick else FULL
    known = sorted(table["clock"])
    out = []
    for R in sizes or known:
        if R not in known:
            raise ValueError(f"size R={R}: this plan has {known}")
        for kernel in sorted(kernels, key=lambda k: k != "numpy"):
            start = t0 if kernel in EPOCH_DEPENDENT else dense_t0
            batches = [(1, 1, 1)] if kernel == "numpy" else table.get(kernel, {}).get(R, [])
            batches = [b for b in batches if b == (1, 1, 1) or not single]
            out += [Config(kernel, R, p, r, start, steps, repeats, seed, d) for p, r, d in batches]
    return out
