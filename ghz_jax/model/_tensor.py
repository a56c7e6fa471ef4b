"""The transition tensor ``P[i, j, k]`` of the GHZ automaton (docs/model.md §2; paper Tables 1–2).

States are σ = 0 (no life), 1 (simple), 2 (complex), 3 (technological civilization).
``k = 0`` is intrinsic evolution, ``k = 1..4`` is forcing by *each* surrounding cell in state
``k − 1`` and ``k = 5`` is the response to an external reset event (docs/model.md §5).

The k = 0..4 elements are given as timescales ``τ ± δτ`` (held here in Myr; constructors and
:meth:`TransitionTensor.replace` demand an explicit unit, and refuse a mean ``τ`` below the step
``dt = 1 Myr`` unless ``allow_sub_step=True``) and turned into per-step probabilities by a
documented conversion. The k = 5
elements are probabilities given a hit. The set of elements in use is static (part of the
pytree structure), so tensors with the same elements can be stacked and ``vmap``-ed over.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import ParameterError, Problem
from ._time import DT_MYR, F32_MAX, F32_TINY, UNITS

N_STATES = 4
N_KINDS = 6
RESET_KIND = 5
SPREAD_MODES = ("entry", "run", "none")
CONVERSIONS = ("exp", "linear")
#: The readings of ``tensor.waiting`` (docs/model.md §2a).
WAITING_MODES = ("memoryless", "uniform", "gamma")
#: The largest gamma shape ``(τ/δτ)²`` accepted: the float32 survival function is accurate to
#: 3.5e-4 there and degrades beyond it (4e-3 at shape 10⁴).
GAMMA_SHAPE_MAX = 900.0
RESET_PRESETS = {
    # docs/model.md §5: a hit sterilizes every living cell (paper, discussion) ...
    "sterilize": {"P_105": 1.0, "P_205": 1.0, "P_305": 1.0},
    # ... or, as an option, simple life survives the event.
    "simple_life_survives": {"P_105": 0.0, "P_215": 1.0, "P_315": 1.0},
}

#: The paper's Table 2 (τ, δτ in years).
PAPER_TABLE2_YR: dict[str, tuple[float, float]] = {
    "P_010": (1.0e9, 1.0e9),
    "P_120": (3.0e9, 1.0e8),
    "P_230": (6.0e8, 1.0e8),
    "P_234": (1.1e8, 1.0e7),
    "P_134": (1.1e8, 1.0e7),
    "P_310": (2.0e7, 1.0e7),
}

#: The panspermia elements (σ = 0 → 1 forced by a neighbour in state 1, 2 or 3; docs/model.md
#: §15), and their ``(τ, δτ)`` in yr when ``panspermia`` switches them on: the paper's "∼ 10^9 yrs
#: for transfer between neighbouring planetary systems at the Solar galactocentric distance".
PANSPERMIA = ("P_012", "P_013", "P_014")
PANSPERMIA_YR = (1.0e9, 0.0)


def panspermia_timescales(unit: str) -> dict[str, tuple[float, float]]:
    """``{name: (τ, δτ)}`` of the panspermia elements at :data:`PANSPERMIA_YR`, in ``unit``
    (``"yr"``, ``"Myr"`` or ``"Gyr"``; 12 significant digits, so 1e9 yr is 1000.0 Myr)."""
    scale = UNITS["yr"] / UNITS[unit]
    return {n: tuple(float(f"{v * scale:.12g}") for v in PANSPERMIA_YR) for n in PANSPERMIA}


#: What a sub-step timescale's error suggests (:meth:`TransitionTensor.from_timescales`).
SUB_STEP_HINT = "pass allow_sub_step=True to accept it"

#: The range of a timescale once cast to the tensor's float32, Myr (docs/model.md §2): a finite
#: ``τ`` or ``δτ`` above ``F32_MAX_MYR`` would become ``inf`` (switching the element off), a
#: positive one below ``F32_TINY_MYR`` (the smallest normal float32) would lose its precision
#: or become 0. The constructors refuse both, checked after the cast.
F32_MAX_MYR, F32_TINY_MYR = F32_MAX, F32_TINY

_NAME = re.compile(r"^P_([0-3])([0-3])([0-5])$")


def parse_element(name: str) -> tuple[int, int, int]:
    """``"P_134"`` → ``(1, 3, 4)``; raises ``ValueError`` on a malformed name (also on one that
    is not a string, docs/model.md §2)."""
    m = _NAME.match(name) if isinstance(name, str) else None
    if m is None:
        raise ValueError(
            f"element {name!r}: expected 'P_ijk' with i, j in 0..3 and k in 0..5 (docs/model.md §2)"
        )
    return int(m[1]), int(m[2]), int(m[3])


def element_name(i: int, j: int, k: int) -> str:
    """The name of element ``P_ijk``: ``(1, 3, 4)`` → ``"P_134"``.

    The inverse of :func:`~ghz_jax.model.parse_element`.

    Args:
        i: the source state, 0–3.
        j: the target state, 0–3.
        k: the channel, 0–5 (docs/model.md §2).

    Returns:
        The name ``"P_ijk"``.
    """
    return f"P_{i}{j}{k}"


def below_step(tau_myr: float) -> bool:
    """Whether a mean timescale (Myr) is below the step ``dt = 1 Myr`` (docs/model.md §1–2).

    Up to a relative 1e-9, so that ``1e6 yr`` or ``0.001 Gyr`` converted to Myr is not below."""
    return bool(tau_myr < DT_MYR * (1.0 - 1e-9))


def step_text() -> str:
    """The step in words with its unit, ``"1 Myr (1e6 yr)"``, for error messages."""
    return f"{DT_MYR:g} Myr ({DT_MYR / UNITS['yr']:.0e} yr)".replace("e+0", "e")


def hazard_from_tau(tau_myr, conversion: str = "exp"):
    """Per-step hazard ``h = −ln(1 − p)`` of a timescale τ (Myr), docs/model.md §2–3.

    ``exp``: ``p = 1 − exp(−dt/τ)`` so ``h = dt/τ`` exactly; ``linear``: ``p = dt/τ`` so
    ``h = −log1p(−dt/τ)`` (τ ≥ dt). ``τ = inf`` gives 0.
    """
    x = DT_MYR / tau_myr
    if conversion == "exp":
        return x
    return -jnp.log1p(-jnp.minimum(x, 1.0))


def probability_from_tau(tau_myr, conversion: str = "exp"):
    """Per-step probability of a timescale τ (Myr); see :func:`hazard_from_tau`."""
    return -jnp.expm1(-hazard_from_tau(tau_myr, conversion))


def tau_from_probability(p, conversion: str = "exp"):
    """Inverse of :func:`probability_from_tau` (Myr); ``p = 0`` gives ``inf``."""
    p = np.asarray(p, dtype=np.float64)
    with np.errstate(divide="ignore"):
        if conversion == "exp":
            return -DT_MYR / np.log1p(-p)
        return DT_MYR / p


class TensorStructure(NamedTuple):
    """The static part of a tensor, all that a kernel's compiled program depends on.

    The element names in use, the spread, the conversion and the waiting-time reading
    (docs/model.md §2, §2a)."""

    elements: tuple[str, ...]
    spread: str = "entry"
    conversion: str = "exp"
    waiting: str = "memoryless"


class TransitionTensor(eqx.Module):
    """Immutable ``P[i, j, k]`` (4 × 4 × 6) of docs/model.md §2, held as timescales.

    Attributes:
        elements: names of the k = 0..4 elements in use, e.g. ``("P_010", ...)`` (static).
        tau_myr: ``(n_elements,)`` mean timescales τ, Myr (``inf`` switches an element off).
        dtau_myr: ``(n_elements,)`` spreads δτ, Myr.
        reset: ``(4, 4)`` ``P[i, j, 5]``, probability of ``i → j`` given a reset hit
            (diagonal unused: "stay" is what is left).
        spread: ``"entry"`` (default: each cell draws τ ~ U[τ − δτ, τ + δτ], clipped below at
            dt, whenever it enters the source state), ``"run"`` (one draw per Monte Carlo run)
            or ``"none"`` (means only). docs/model.md §2.
        conversion: ``"exp"`` (default, ``p = 1 − exp(−dt/τ)``) or ``"linear"`` (``p = dt/τ``).
        waiting: how an intrinsic (k = 0) element's ``τ ± δτ`` becomes a waiting time:
            ``"memoryless"`` (default: a constant hazard, the spread and conversion above),
            ``"uniform"`` or ``"gamma"`` (a timer whose duration has that law; spread and
            conversion then apply to the forced elements only). docs/model.md §2a.

    Build one with :meth:`from_timescales`, :meth:`from_probabilities` or :func:`fiducial`;
    those validate every value and name each bad element in one error. Built directly, the
    structure is checked (values may be tracers): ``elements`` a tuple of distinct off-diagonal
    k = 0..4 names, ``tau_myr``/``dtau_myr`` of shape ``(..., n_elements)`` and ``reset`` of
    ``(..., 4, 4)``, numeric, with one batch shape ``...``; a
    :class:`~ghz_jax.model.ParameterError` names the field or element.
    """

    elements: tuple[str, ...] = eqx.field(static=True)
    tau_myr: jax.Array
    dtau_myr: jax.Array
    reset: jax.Array
    spread: str = eqx.field(static=True, default="entry")
    conversion: str = eqx.field(static=True, default="exp")
    waiting: str = eqx.field(static=True, default="memoryless")

    def __check_init__(self):
        # Only structural checks here (docs/model.md §2): values may be tracers under jit/vmap.
        problems = [
            Problem(name, f"allowed {modes}", value, str(modes))
            for name, value, modes in (("spread", self.spread, SPREAD_MODES),
                                       ("conversion", self.conversion, CONVERSIONS),
                                       ("waiting", self.waiting, WAITING_MODES))
            if value not in modes
        ]
        problems += _element_problems(self.elements)
        named = isinstance(self.elements, tuple) and all(isinstance(e, str) for e in self.elements)
        n = len(self.elements) if named else None
        batches = {}
        for field, want in (("tau_myr", (n,)), ("dtau_myr", (n,)), ("reset", (4, 4))):
            if n is None and field != "reset":
                continue  # no element count to check the shapes against
            value = getattr(self, field)
            shape = tuple(jnp.shape(value))
            if shape[-len(want):] != want:
                expected = "(..., " + ", ".join(map(str, want)) + ")"
                problems.append(Problem(field, f"shape {shape}, expected {expected}", shape,
                                        expected, show_value=False))
            elif not _numeric(value):
                problems.append(Problem(field, f"dtype {np.asarray(value).dtype}, expected numbers",
                                        None, "a float array", show_value=False))
            else:
                batches[field] = shape[:len(shape) - len(want)]
        if len(batches) == 3 and len(set(batches.values())) > 1:
            problems.append(Problem(
                "tau_myr", "batch shapes differ: " + ", ".join(f"{f} {b}" for f, b in batches.items())
                + "; tau_myr, dtau_myr and reset must share their leading (batch) axes (stack() "
                "builds a batch)", batches, "equal batch shapes", show_value=False))
        if problems:
            raise ParameterError("TransitionTensor", problems)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_timescales(
        cls,
        timescales: Mapping[str, float | tuple[float, float]],
        *,
        unit: str,
        resets: str | Mapping[str, float] = "sterilize",
        spread: str = "entry",
        conversion: str = "exp",
        waiting: str = "memoryless",
        allow_sub_step: bool = False,
    ) -> TransitionTensor:
        """Tensor from timescales of the k = 0..4 elements (docs/model.md §2).

        Args:
            timescales: ``{"P_ijk": τ or (τ, δτ)}`` for k = 0..4, off-diagonal, in ``unit``;
                ``τ = inf`` switches an element off. Numbers only (not strings or bools); once
                cast to the tensor's float32 a finite ``τ``, ``δτ`` and ``τ + δτ`` must stay
                within ``[F32_TINY_MYR, F32_MAX_MYR]`` Myr (about 1.2e-38 to 3.4e38; ``δτ`` may
                be 0).
            unit: ``"yr"``, ``"Myr"`` or ``"Gyr"``; required, never guessed.
            resets: the reset response (k = 5): a preset name (``"sterilize"``,
                ``"simple_life_survives"``) or ``{"P_ij5": probability}`` (row sums ≤ 1),
                docs/model.md §5.
            spread: ``"entry"``, ``"run"`` or ``"none"``.
            conversion: ``"exp"`` or ``"linear"`` (the latter needs ``τ ≥ dt = 1 Myr``
                whatever ``allow_sub_step`` says: ``p = dt/τ`` would exceed 1).
            waiting: ``"memoryless"``, ``"uniform"`` or ``"gamma"`` (docs/model.md §2a);
                ``"gamma"`` needs every finite intrinsic element to have ``δτ = 0`` or
                ``(τ/δτ)² ≤ 900`` (``δτ ≥ τ/30``), where its float32 survival function is
                accurate.
            allow_sub_step: accept a mean ``τ`` below the step ``dt = 1 Myr`` (``1e6 yr``,
                ``0.001 Gyr``). Off by default: a timescale the 1-Myr step cannot resolve is
                almost always a unit mix-up (``600`` meant in Myr, read in yr).

        Returns:
            The tensor, elements sorted by ``(i, j, k)``, ``tau_myr`` and ``dtau_myr``
            ``(n_elements,)`` float32 in Myr, ``reset`` ``(4, 4)`` float32.

        Raises:
            ParameterError: kind ``"TransitionTensor"``, naming every bad element (param
                ``"P_ijk"``) and argument (``"timescales"``, ``"unit"``, ``"resets"``,
                ``"spread"``, ``"conversion"``, ``"waiting"``, ``"allow_sub_step"``) at once; a ``τ`` below the
                step (unless ``allow_sub_step``) as ``"P_ijk: tau = 600 yr is below the step
                dt = 1 Myr (1e6 yr); pass allow_sub_step=True to accept it"``, a value out of
                the float32 range as ``"P_ijk: dtau = 1e+300 yr overflows float32 (largest
                3.4e+38 Myr)"``.
        """
        _check_flag(allow_sub_step)
        return _build(cls, timescales, unit, resets, spread, conversion,
                      sub_step_ok=lambda name: allow_sub_step, waiting=waiting)

    @classmethod
    def from_probabilities(
        cls, P, *, spread: str = "none", conversion: str = "exp"
    ) -> TransitionTensor:
        """Tensor from a dense ``(4, 4, 6)`` per-step probability array (no spreads).

        Nonzero off-diagonal k = 0..4 entries become elements, their timescales the inverse
        of the conversion; ``P[..., 5]`` is the reset response. Diagonal entries must be 0
        (they are not inputs).

        Args:
            P: ``(4, 4, 6)`` probabilities per step, each in ``[0, 1]``.
            spread: the spread mode (default ``"none"``; the timescales carry ``δτ = 0``).
            conversion: ``"exp"`` or ``"linear"``, used to turn ``p`` into ``τ``.

        Returns:
            The tensor, as :meth:`from_timescales` builds it.

        Raises:
            ParameterError: kind ``"TransitionTensor"``, for something that is no array of
                numbers, a wrong shape, or every entry outside ``[0, 1]``, on the diagonal or
                (k = 0..4) so small that its timescale would overflow float32.
        """
        try:
            P = np.asarray(P, dtype=np.float64)
        except (TypeError, ValueError):
            raise ParameterError("TransitionTensor", Problem(
                "P", f"expected a (4, 4, 6) array of probabilities, got {_what(P)}", P,
                "(4, 4, 6) numbers in [0, 1]", show_value=False)) from None
        if P.shape != (N_STATES, N_STATES, N_KINDS):
            raise ParameterError("TransitionTensor", Problem(
                "P", f"shape {P.shape}, expected (4, 4, 6)", P.shape, "(4, 4, 6)", show_value=False))
        problems = []
        for i, j, k in np.ndindex(P.shape):
            p, name = float(P[i, j, k]), element_name(i, j, k)
            if not (0.0 <= p <= 1.0):
                problems.append(_out_of_unit(name, p))
            elif i == j and p != 0:
                problems.append(_diagonal(name, p))
            elif k != RESET_KIND and p > 0 and _tau_of(p, conversion) > F32_MAX_MYR:
                problems.append(Problem(
                    name, f"p = {p:g} is below the smallest per-step probability a float32 "
                    f"timescale holds (tau = dt/p would exceed {F32_MAX_MYR:.3g} Myr); give p = 0 "
                    "to switch the element off", p, "0 or [1 / 3.4e38, 1]", show_value=False))
        if problems:
            raise ParameterError("TransitionTensor", problems)
        scales = {}
        for i, j, k in zip(*np.nonzero(P[:, :, :RESET_KIND])):
            tau = float(tau_from_probability(P[i, j, k], conversion))
            # p = 1 under "exp" needs tau = 0; the smallest positive float32 gives h = inf -> p = 1.
            scales[element_name(i, j, k)] = max(tau, F32_TINY)
        resets = {element_name(i, j, 5): float(P[i, j, 5]) for i, j in zip(*np.nonzero(P[..., 5]))}
        # p > 1 - exp(-1) means tau < dt: a per-step probability asks for it, so it is accepted.
        return cls.from_timescales(
            scales, unit="Myr", resets=resets, spread=spread, conversion=conversion,
            allow_sub_step=True,
        )

    # ----------------------------------------------------------------- access
    @property
    def structure(self) -> TensorStructure:
        """The static structure (elements, spread, conversion, waiting) that fixes compiled
        programs."""
        return TensorStructure(self.elements, self.spread, self.conversion, self.waiting)

    def index(self, name: str) -> int:
        """Position of a k = 0..4 element in ``elements``; ``KeyError`` if not in use."""
        parse_element(name)
        try:
            return self.elements.index(name)
        except ValueError:
            raise KeyError(f"{name} is not an element of this tensor (elements: {self.elements})")

    def timescale(self, name: str) -> tuple[jax.Array, jax.Array]:
        """``(τ, δτ)`` of an element, Myr."""
        a = self.index(name)
        return self.tau_myr[..., a], self.dtau_myr[..., a]

    def __getitem__(self, name: str) -> jax.Array:
        """Mean per-step probability of an element by name, e.g. ``tensor["P_134"]``.

        Elements not in use are 0; k = 5 elements come from :attr:`reset`."""
        i, j, k = parse_element(name)
        if k == RESET_KIND:
            return self.reset[..., i, j]
        if name not in self.elements:
            return jnp.zeros(jnp.shape(self.tau_myr)[:-1])
        return probability_from_tau(self.timescale(name)[0], self.conversion)

    def probabilities(self) -> jax.Array:
        """Dense ``(..., 4, 4, 6)`` array of mean per-step probabilities (diagonal 0)."""
        batch = jnp.shape(self.tau_myr)[:-1]
        P = jnp.zeros(batch + (N_STATES, N_STATES, N_KINDS))
        if self.elements:
            i, j, k = np.array([parse_element(n) for n in self.elements]).T
            P = P.at[..., i, j, k].set(probability_from_tau(self.tau_myr, self.conversion))
        return P.at[..., RESET_KIND].set(self.reset)

    def reset_matrix(self) -> jax.Array:
        """``(..., 4, 4)`` row-stochastic response to a hit (docs/model.md §3 step 1).

        ``P[i, :, 5]`` with the diagonal filled by what is left."""
        off = self.reset * (1.0 - jnp.eye(N_STATES))
        return off + jnp.eye(N_STATES) * (1.0 - off.sum(-1, keepdims=True))

    def in_steps(self, substeps: int) -> TransitionTensor:
        """The tensor as a kernel stepping ``dt = 1/substeps`` Myr reads it (docs/model.md
        §18): every ``τ`` and ``δτ`` in steps (``× substeps``; unchanged for 1), so that each
        per-step probability, clip and timer duration of §2–§3 is the one for ``dt``. The
        reset response is per hit and does not change. Traceable."""
        if substeps == 1:
            return self
        return eqx.tree_at(lambda t: (t.tau_myr, t.dtau_myr), self,
                           (self.tau_myr * substeps, self.dtau_myr * substeps))

    def replace(
        self, *, unit: str | None = None, allow_sub_step: bool = False,
        **timescales: float | tuple[float, float],
    ) -> TransitionTensor:
        """A copy with some elements' ``τ`` or ``(τ, δτ)`` replaced (validated).

        E.g. ``tensor.replace(unit="Myr", P_134=(50, 10))``, the same tensor as
        ``tensor.replace(unit="Gyr", P_134=(0.05, 0.01))``. An element not in use is added.

        Args:
            unit: ``"yr"``, ``"Myr"`` or ``"Gyr"``, the unit of every value given;
                required (keyword-only), never guessed.
            allow_sub_step: accept a new mean ``τ`` below the step ``dt = 1 Myr`` (see
                :meth:`from_timescales`). The elements not replaced keep their values
                unchecked against the step: they were accepted when this tensor was built.
            **timescales: ``P_ijk = τ`` or ``(τ, δτ)`` in ``unit`` (k = 0..4, ``τ = inf``
                switches an element off).

        Returns:
            The new tensor, spread, conversion, waiting reading and reset response unchanged.

        Raises:
            TypeError: no ``unit`` given.
            ParameterError: kind ``"TransitionTensor"``, for a bad unit or value, as
                :meth:`from_timescales`.
        """
        _check_flag(allow_sub_step)
        if unit is None:
            raise TypeError(
                "TransitionTensor.replace() needs the unit of the timescales: pass "
                f"unit= one of {', '.join(map(repr, UNITS))} (keyword-only, never guessed), "
                "e.g. tensor.replace(unit=\"Myr\", P_134=(50, 10))")
        if not (isinstance(unit, str) and unit in UNITS):
            raise ParameterError("TransitionTensor", Problem(
                "unit", f"allowed {tuple(UNITS)}", unit, str(tuple(UNITS))))
        per_unit = UNITS[unit]  # Myr per unit
        current: dict = {
            n: (float(t) / per_unit, float(d) / per_unit)
            for n, t, d in zip(self.elements, np.asarray(self.tau_myr, np.float64),
                               np.asarray(self.dtau_myr, np.float64))
        }
        current.update(timescales)
        resets = {
            element_name(i, j, 5): float(self.reset[i, j])
            for i in range(N_STATES) for j in range(N_STATES) if i != j and self.reset[i, j] != 0
        }
        return _build(type(self), current, unit, resets, self.spread, self.conversion,
                      sub_step_ok=lambda name: allow_sub_step or name not in timescales,
                      waiting=self.waiting)

    def mean_hazards(self, n_grid: int = 200_001) -> jax.Array:
        """``(n_elements,)`` mean per-step hazard each element actually applies, given the spread.

        With δτ = τ the mean rate is several times 1/τ (docs/model.md §2; reported, not
        hidden). For ``spread="none"`` this is ``h(τ)``. The memoryless reading only: a timer
        (docs/model.md §2a) has no constant hazard, so another ``waiting`` raises ValueError."""
        if self.waiting != "memoryless":
            raise ValueError(f"mean_hazards: waiting = {self.waiting!r} makes the intrinsic "
                             "elements timers without a constant hazard; it needs 'memoryless'")
        h0 = hazard_from_tau(self.tau_myr, self.conversion)
        if self.spread == "none":
            return h0
        u = (jnp.arange(n_grid) + 0.5) / n_grid
        tau = draw_tau(self.tau_myr[..., None], self.dtau_myr[..., None], u)
        return hazard_from_tau(tau, self.conversion).mean(-1)

    def to_dict(self) -> dict:
        """Plain, TOML-ready description (timescales in yr), inverse of :meth:`from_dict`."""
        return {
            "unit": "yr",
            "spread": self.spread,
            "conversion": self.conversion,
            "waiting": self.waiting,
            "timescales": {
                n: [float(t) / UNITS["yr"], float(d) / UNITS["yr"]]
                for n, t, d in zip(self.elements, np.asarray(self.tau_myr), np.asarray(self.dtau_myr))
            },
            "resets": {
                element_name(i, j, 5): float(self.reset[i, j])
                for i in range(N_STATES) for j in range(N_STATES) if i != j
                and float(self.reset[i, j]) != 0.0
            },
        }

    @classmethod
    def from_dict(cls, d: Mapping, *, allow_sub_step: bool = False) -> TransitionTensor:
        """Inverse of :meth:`to_dict`; keys ``unit, spread, conversion, waiting, timescales,
        resets, panspermia``.

        ``unit`` is required; ``panspermia = True`` adds the elements of :data:`PANSPERMIA` at
        :data:`PANSPERMIA_YR` where ``timescales`` does not give them (docs/model.md §15), as
        the configuration's ``tensor.panspermia`` does; ``allow_sub_step`` accepts a mean ``τ``
        below the step ``dt = 1 Myr``, as in :meth:`from_timescales` (which raises the errors)."""
        allowed = {"unit", "spread", "conversion", "waiting", "timescales", "resets", "panspermia"}
        if not isinstance(d, Mapping):
            raise ParameterError("TransitionTensor", Problem(
                "d", f"expected a mapping with keys {sorted(allowed)}, got {_what(d)}", d,
                "a mapping", show_value=False))
        problems = [
            Problem(key, f"unknown key; allowed {sorted(allowed)}", d[key], str(sorted(allowed)),
                    show_value=False)
            for key in sorted(set(d) - allowed, key=str)
        ]
        if "unit" not in d:
            problems.append(Problem("unit", "required ('yr', 'Myr' or 'Gyr'), never guessed", None,
                                    str(tuple(UNITS)), show_value=False))
        if not isinstance(d.get("panspermia", False), bool):
            problems.append(Problem("panspermia", "must be True or False", d["panspermia"],
                                    "True | False"))
        if problems:
            raise ParameterError("TransitionTensor", problems)
        timescales = d.get("timescales", {})
        if d.get("panspermia") and d["unit"] in UNITS and isinstance(timescales, Mapping):
            timescales = {**panspermia_timescales(d["unit"]), **timescales}
        return cls.from_timescales(
            timescales,
            unit=d["unit"],
            resets=d.get("resets", "sterilize"),
            spread=d.get("spread", "entry"),
            conversion=d.get("conversion", "exp"),
            waiting=d.get("waiting", "memoryless"),
            allow_sub_step=allow_sub_step,
        )


def _build(cls, timescales, unit, resets, spread, conversion, sub_step_ok,
           waiting: str = "memoryless") -> TransitionTensor:
    """The validating constructor behind :meth:`TransitionTensor.from_timescales` and
    :meth:`TransitionTensor.replace` (docs/model.md §2).

    Args:
        cls: the class to build.
        timescales: ``{"P_ijk": τ or (τ, δτ)}`` in ``unit``.
        unit: ``"yr"``, ``"Myr"`` or ``"Gyr"``.
        resets: the reset preset name or ``{"P_ij5": probability}``.
        spread: the spread mode.
        conversion: ``"exp"`` or ``"linear"``.
        sub_step_ok: ``name -> bool``, whether element ``name`` may have a mean ``τ`` below
            the step ``dt = 1 Myr`` (never with conversion ``"linear"``: ``p = dt/τ > 1``).
        waiting: the waiting-time reading (docs/model.md §2a).

    Returns:
        The tensor, ``tau_myr`` and ``dtau_myr`` in Myr.

    Raises:
        ParameterError: kind ``"TransitionTensor"``, every problem found.
    """
    problems: list[Problem] = []
    unit_ok = isinstance(unit, str) and unit in UNITS
    if not unit_ok:
        problems.append(Problem("unit", f"allowed {tuple(UNITS)}", unit, str(tuple(UNITS))))
    scale = UNITS[unit] if unit_ok else 1.0
    names, taus, dtaus = [], [], []
    if not isinstance(timescales, Mapping):
        problems.append(Problem("timescales", "expected a mapping {'P_ijk': tau or (tau, dtau)}, "
                                f"got {_what(timescales)}", timescales,
                                "{'P_ijk': tau or (tau, dtau)}", show_value=False))
        timescales = {}
    for name, value in timescales.items():
        try:
            i, j, k = parse_element(name)
        except ValueError:
            problems.append(_malformed(name))
            continue
        if k == RESET_KIND:
            problems.append(Problem(name, "k = 5 elements are reset probabilities, pass them "
                                    "in resets", value, "k in 0..4", show_value=False))
            continue
        if i == j:
            problems.append(_diagonal(name, value))
            continue
        pair = _timescale_pair(value)
        if pair is None:
            problems.append(Problem(name, f"expected tau or (tau, dtau), numbers in {unit}; got "
                                    f"{_what(value)}", value, "tau or (tau, dtau)"))
            continue
        tau, dtau = pair
        found = len(problems)
        if not (tau > 0):  # also catches NaN
            problems.append(Problem(name, f"tau = {tau} {unit}, must be > 0 (inf switches it "
                                    "off)", tau, "tau > 0", show_value=False))
        if not (0 <= dtau < np.inf):
            problems.append(Problem(name, f"dtau = {dtau} {unit}, must be finite and >= 0",
                                    dtau, "dtau finite, >= 0", show_value=False))
        if tau > 0 and unit_ok and below_step(tau * scale) and (
                conversion == "linear" or not sub_step_ok(name)):
            if conversion == "linear":
                message = (f"tau = {tau:g} {unit} is below the step dt = {step_text()} with "
                           "conversion 'linear': p = dt/tau > 1")
            else:
                message = (f"tau = {tau:g} {unit} is below the step dt = {step_text()}; "
                           f"{SUB_STEP_HINT}")
            problems.append(Problem(name, message, tau, f"tau >= dt = {step_text()}",
                                    show_value=False))
        if len(problems) == found and unit_ok:  # the values are fine in float64: and in float32?
            problems += _float32_problems(name, tau, dtau, unit, scale)
        if len(problems) == found and waiting == "gamma" and k == 0:
            problems += _gamma_problems(name, tau, dtau, unit)
        names.append(name)
        taus.append(tau * scale)
        dtaus.append(dtau * scale)
    reset = _reset_matrix(resets, problems)
    if len(set(names)) != len(names):
        problems.append(Problem("timescales", "an element is given twice", names,
                                "each element once", show_value=False))
    for option, value, modes in (("spread", spread, SPREAD_MODES),
                                 ("conversion", conversion, CONVERSIONS),
                                 ("waiting", waiting, WAITING_MODES)):
        if value not in modes:
            problems.append(Problem(option, f"allowed {modes}", value, str(modes)))
    if problems:
        raise ParameterError("TransitionTensor", problems)
    order = sorted(range(len(names)), key=lambda a: parse_element(names[a]))
    return cls(
        elements=tuple(names[a] for a in order),
        tau_myr=jnp.asarray([taus[a] for a in order], dtype=jnp.float32),
        dtau_myr=jnp.asarray([dtaus[a] for a in order], dtype=jnp.float32),
        reset=jnp.asarray(reset, dtype=jnp.float32),
        spread=spread,
        conversion=conversion,
        waiting=waiting,
    )


def _gamma_problems(name: str, tau: float, dtau: float, unit: str) -> list[Problem]:
    """A gamma timer too narrow for the float32 survival function (docs/model.md §2a)."""
    if not (np.isfinite(tau) and dtau > 0 and (tau / dtau) ** 2 > GAMMA_SHAPE_MAX * (1 + 1e-9)):
        return []
    return [Problem(
        name, f"tau = {tau:g} {unit} with dtau = {dtau:g} {unit} under waiting 'gamma': the "
        f"shape (tau/dtau)^2 = {(tau / dtau) ** 2:.4g} exceeds {GAMMA_SHAPE_MAX:g}, beyond the "
        "float32 survival function's accuracy; give dtau >= tau/30, dtau = 0 (a fixed duration) "
        "or waiting 'uniform'", dtau, f"dtau = 0 or dtau >= tau/{GAMMA_SHAPE_MAX ** 0.5:g}",
        show_value=False)]


def draw_tau(tau_myr, dtau_myr, u):
    """τ drawn uniformly on ``[τ − δτ, τ + δτ]`` from ``u``, clipped below at dt (docs/model.md §2).

    Args:
        tau_myr: mean timescales τ, Myr.
        dtau_myr: spreads δτ, Myr, broadcasting with ``tau_myr``.
        u: uniforms in ``[0, 1)``, broadcasting with both.

    Returns:
        The drawn timescales, Myr, at least ``dt = 1`` Myr, of the broadcast shape.
    """
    return jnp.maximum(tau_myr + dtau_myr * (2.0 * u - 1.0), DT_MYR)


def _number(x) -> float | None:
    """``x`` as a float if it is one real number (not a string, bool or array), else ``None``."""
    if isinstance(x, (str, bytes, bool, np.bool_, Sequence, Mapping)):
        return None
    try:
        return float(x) if np.ndim(x) == 0 else None
    except (TypeError, ValueError):
        return None


def _timescale_pair(value) -> tuple[float, float] | None:
    """``(τ, δτ)`` of a timescale given as ``τ`` or ``(τ, δτ)`` (docs/model.md §2), or ``None``
    for anything else (a string, ``None``, a sequence of other than two numbers)."""
    tau = _number(value)
    if tau is not None:
        return tau, 0.0
    if isinstance(value, (str, bytes, Mapping)):
        return None
    if not isinstance(value, Sequence):  # an array of two numbers will do too
        try:
            if np.ndim(value) != 1:
                return None
        except (TypeError, ValueError):
            return None
    if len(value) != 2:
        return None
    tau, dtau = (_number(v) for v in value)
    return None if tau is None or dtau is None else (tau, dtau)


def _what(value) -> str:
    """What a value is, for an error message: ``"None"``, ``"a string ('1e8')"``, ``"3 items"``."""
    if value is None:
        return "None"
    if isinstance(value, (str, bytes)):
        return f"a string ({value!r})"
    if isinstance(value, (bool, np.bool_)):
        return f"a bool ({value!r})"
    if isinstance(value, Sequence):
        return f"{len(value)} item" + ("" if len(value) == 1 else "s")
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    return f"a value of type {type(value).__name__}"


def _float32(x: float) -> float:
    """``x`` once cast to float32 (as the tensor holds it), as a Python float."""
    with np.errstate(over="ignore", under="ignore"):
        return float(np.float32(x))


def _float32_problems(name: str, tau: float, dtau: float, unit: str, scale: float) -> list[Problem]:
    """Float32 overflow and underflow of an element's ``τ`` and ``δτ`` (docs/model.md §2).

    Checked after the cast the tensor makes: a finite ``τ`` that becomes ``inf`` would switch
    the element off, one below the smallest normal float32 would become 0 or lose precision;
    likewise ``δτ``, and the largest draw ``τ + δτ`` of the spread must stay finite.

    Args:
        name: the element, ``"P_ijk"``.
        tau: its mean timescale in ``unit``, > 0 (``inf``: off).
        dtau: its spread in ``unit``, finite and >= 0.
        unit: the unit of ``tau`` and ``dtau``.
        scale: Myr per ``unit``.

    Returns:
        A :class:`Problem` per value out of the float32 range, each naming ``name``.
    """
    out = []
    allowed = f"{F32_TINY_MYR:.3g} to {F32_MAX_MYR:.3g} Myr (float32), tau = inf for off"
    t32, d32 = _float32(tau * scale), _float32(dtau * scale)
    if tau < np.inf and t32 == np.inf:
        out.append(Problem(name, f"tau = {tau:g} {unit} overflows float32 (largest "
                           f"{F32_MAX_MYR:.3g} Myr) and would switch the element off; give tau = "
                           "inf for that", tau, allowed, show_value=False))
    elif t32 < F32_TINY_MYR:
        out.append(Problem(name, f"tau = {tau:g} {unit} underflows float32 (smallest normal "
                           f"{F32_TINY_MYR:.3g} Myr)", tau, allowed, show_value=False))
    if d32 == np.inf:
        out.append(Problem(name, f"dtau = {dtau:g} {unit} overflows float32 (largest "
                           f"{F32_MAX_MYR:.3g} Myr)", dtau, allowed, show_value=False))
    elif 0 < dtau and d32 < F32_TINY_MYR:
        out.append(Problem(name, f"dtau = {dtau:g} {unit} underflows float32 (smallest normal "
                           f"{F32_TINY_MYR:.3g} Myr); give dtau = 0 for no spread", dtau, allowed,
                           show_value=False))
    elif t32 < np.inf and _float32(t32 + d32) == np.inf:
        out.append(Problem(name, f"tau + dtau = {tau + dtau:g} {unit} overflows float32 (largest "
                           f"{F32_MAX_MYR:.3g} Myr): the draws of the spread would become inf",
                           tau + dtau, allowed, show_value=False))
    return out


def _tau_of(p: float, conversion: str) -> float:
    """The timescale (Myr) of a per-step probability ``p > 0``, float64, ``inf`` past its range."""
    with np.errstate(over="ignore", divide="ignore"):
        return float(tau_from_probability(p, conversion))


def _check_flag(allow_sub_step) -> None:
    """Refuse an ``allow_sub_step`` that is not a bool (``"no"`` would read as true)."""
    if not isinstance(allow_sub_step, (bool, np.bool_)):
        raise ParameterError("TransitionTensor", Problem(
            "allow_sub_step", "must be True or False", allow_sub_step, "True or False"))


def _numeric(x) -> bool:
    """Whether an array (or tracer) holds numbers: a float or integer dtype."""
    try:
        dtype = jnp.result_type(x)
    except (TypeError, ValueError):
        return False
    return bool(jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer))


def _element_problems(elements) -> list[Problem]:
    """Problems of a tensor's ``elements`` field: a tuple of distinct names of k = 0..4,
    off-diagonal elements ``P_ijk`` (docs/model.md §2)."""
    if not (isinstance(elements, tuple) and all(isinstance(n, str) for n in elements)):
        return [Problem("elements", f"expected a tuple of element names 'P_ijk', got "
                        f"{_what(elements)}", elements, "a tuple of 'P_ijk'", show_value=False)]
    problems = []
    for name in elements:
        try:
            i, j, k = parse_element(name)
        except ValueError:
            problems.append(_malformed(name))
            continue
        if k == RESET_KIND or i == j:
            problems.append(Problem(name, "not a timescale element: elements are off-diagonal "
                                    "P_ijk with k in 0..4 (k = 5 is the reset response)", name,
                                    "i != j, k in 0..4", show_value=False))
    if len(set(elements)) != len(elements):
        problems.append(Problem("elements", "an element is listed twice", elements,
                                "each element once", show_value=False))
    return problems


def _malformed(name) -> Problem:
    return Problem(str(name), "not an element name: expected 'P_ijk' with i, j in 0..3 and k in "
                   "0..5 (docs/model.md §2)", name, "P_ijk, i, j in 0..3, k in 0..5",
                   show_value=False)


def _diagonal(name: str, value) -> Problem:
    return Problem(name, "diagonal elements are not inputs ('stay' is what is left)", value,
                   "i != j", show_value=False)


def _out_of_unit(name: str, p: float) -> Problem:
    return Problem(name, f"p = {p}, must lie in [0, 1]", p, "[0, 1]", show_value=False)


def _reset_matrix(resets, problems: list[Problem]) -> np.ndarray:
    """The ``(4, 4)`` matrix ``P[i, j, 5]`` of a preset name or ``{"P_ij5": p}``; appends a
    :class:`Problem` to ``problems`` for each bad entry (those entries stay 0)."""
    if isinstance(resets, str):
        if resets not in RESET_PRESETS:
            problems.append(Problem(
                "resets", f"allowed presets {tuple(RESET_PRESETS)} or a mapping of P_ij5 "
                "probabilities", resets, f"{tuple(RESET_PRESETS)} or {{'P_ij5': p}}"))
            return np.zeros((4, 4))
        resets = RESET_PRESETS[resets]
    m = np.zeros((N_STATES, N_STATES))
    if not isinstance(resets, Mapping):
        problems.append(Problem(
            "resets", f"expected a preset name {tuple(RESET_PRESETS)} or a mapping of P_ij5 "
            f"probabilities, got {_what(resets)}", resets,
            f"{tuple(RESET_PRESETS)} or {{'P_ij5': p}}", show_value=False))
        return m
    for name, p in resets.items():
        try:
            i, j, k = parse_element(name)
        except ValueError:
            problems.append(_malformed(name))
            continue
        if _number(p) is None:
            problems.append(Problem(name, f"expected a probability (a number in [0, 1]), got "
                                    f"{_what(p)}", p, "[0, 1]"))
            continue
        p = _number(p)
        if k != RESET_KIND:
            problems.append(Problem(name, "resets take k = 5 elements only", p, "k = 5",
                                    show_value=False))
        elif i == j:
            problems.append(_diagonal(name, p))
        elif not (0.0 <= p <= 1.0):
            problems.append(_out_of_unit(name, p))
        else:
            m[i, j] = p
    for i in range(N_STATES):
        if m[i].sum() > 1.0 + 1e-9:
            problems.append(Problem(
                "resets", f"the probabilities P_{i}j5 of leaving state {i} sum to {m[i].sum():g}, "
                "must be <= 1", float(m[i].sum()), "sum over j of P_ij5 <= 1", show_value=False))
    return m


def fiducial(
    *, spread: str = "entry", conversion: str = "exp", resets: str = "sterilize",
    p034: bool = False, waiting: str = "memoryless",
) -> TransitionTensor:
    """The paper's Table 2 (docs/model.md §2).

    Args:
        spread: ``"entry"`` (default), ``"run"`` or ``"none"``.
        conversion: ``"exp"`` (default) or ``"linear"``.
        resets: the reset response preset, ``"sterilize"`` (default) or
            ``"simple_life_survives"`` (docs/model.md §5).
        p034: add ``P_034 = P_134`` (the paper's discussion).
        waiting: the waiting-time reading, ``"memoryless"`` (default), ``"uniform"`` or
            ``"gamma"`` (docs/model.md §2a).

    Returns:
        The tensor of the six Table 2 elements (seven with ``p034``).
    """
    table = dict(PAPER_TABLE2_YR)
    if p034:
        table["P_034"] = table["P_134"]
    return TransitionTensor.from_timescales(
        table, unit="yr", resets=resets, spread=spread, conversion=conversion, waiting=waiting
    )


def sweep_timescales(timescales: Mapping[str, Sequence[float]], elements: Sequence[str],
                     taus: Sequence[float]) -> list[dict[str, list[float]]]:
    """The ``{"P_ijk": [τ, δτ]}`` timescales of each point of a sweep (docs/model.md §2): every
    element of ``elements`` takes the point's ``τ`` (in the mapping's unit) and keeps its own
    ``δτ``; the other elements are as given. One point per value of ``taus``."""
    return [{**{n: list(v) for n, v in timescales.items()},
             **{n: [tau, timescales[n][1]] for n in elements}} for tau in taus]


def stack(tensors: Iterable[TransitionTensor]) -> TransitionTensor:
    """Stack tensors with the same elements and options into one batched tensor.

    The batch has a leading "points" axis, for ``vmap`` over transition-tensor space
    (docs/model.md §2); tensors that differ (elements, spread, conversion, waiting or shapes) and items
    that are no tensors raise a :class:`~ghz_jax.model.ParameterError` naming each
    (``"tensors[1]"``)."""
    tensors = list(tensors)
    if not tensors:
        raise ParameterError("TransitionTensor", Problem(
            "tensors", "need at least one tensor", [], "a non-empty sequence", show_value=False))
    problems = [
        Problem(f"tensors[{a}]", f"not a TransitionTensor: {_what(t)}", None, "a TransitionTensor",
                show_value=False)
        for a, t in enumerate(tensors) if not isinstance(t, TransitionTensor)
    ]
    if problems:
        raise ParameterError("TransitionTensor", problems)
    first = tensors[0]

    def shapes(t):
        return tuple(tuple(jnp.shape(x)) for x in (t.tau_myr, t.dtau_myr, t.reset))

    for a, t in enumerate(tensors[1:], 1):
        if t.structure != first.structure:
            problems.append(Problem(
                f"tensors[{a}]", "elements/spread/conversion/waiting differ from tensors[0]; a "
                "batch must share them (switch an element off with tau = inf instead)",
                tuple(t.structure), "the elements, spread, conversion and waiting of tensors[0]",
                show_value=False))
        elif shapes(t) != shapes(first):
            problems.append(Problem(
                f"tensors[{a}]", f"tau_myr shape {shapes(t)[0]} differs from tensors[0]'s "
                f"{shapes(first)[0]}; stack tensors of one shape (all single tensors, or batches "
                "of one size)", shapes(t), "the shapes of tensors[0]", show_value=False))
    if problems:
        raise ParameterError("TransitionTensor", problems)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *tensors)


def _duration(myr: float) -> str:
    """A timescale in the unit that reads best: ``50 Myr``, ``1.2 Gyr``, ``0.5 Myr``."""
    if myr == np.inf:
        return "off"
    return f"{myr / 1e3:.3g} Gyr" if myr >= 1e3 else f"{myr:.3g} Myr"


def point_labels(tensor: TransitionTensor) -> list[str]:
    """One label per point of a tensor (or batch), naming what differs from Table 2.

    The paper's Table 2 is docs/model.md §2. E.g. ``"τ_134 = τ_234 = 50 Myr"``; elements
    with equal changes are grouped, a changed spread δτ is given as ``± δτ``, an element
    switched off as ``off``; a spread, conversion, waiting reading or reset response other than the default is
    named too. ``"fiducial (Table 2)"`` only for a tensor that is the paper's in every
    respect."""
    taus = np.atleast_2d(np.asarray(tensor.tau_myr, np.float64))
    dtaus = np.atleast_2d(np.asarray(tensor.dtau_myr, np.float64))
    table = {n: (t * UNITS["yr"], d * UNITS["yr"]) for n, (t, d) in PAPER_TABLE2_YR.items()}
    labels = []
    for tau, dtau in zip(taus, dtaus):
        groups: dict[str, list[str]] = {}
        for name in sorted(set(table) | set(tensor.elements)):
            have = (float(tau[tensor.elements.index(name)]), float(dtau[tensor.elements.index(name)])) \
                if name in tensor.elements else (np.inf, 0.0)
            want = table.get(name, (np.inf, 0.0))
            if np.allclose(have, want, rtol=1e-5, atol=0.0) or have == want:
                continue
            value = _duration(have[0])
            if have[0] != np.inf and not np.isclose(have[1], want[1], rtol=1e-5):
                value += f" ± {_duration(have[1])}"
            groups.setdefault(value, []).append("τ_" + name[2:])
        parts = [" = ".join(names) + f" = {v}" for v, names in groups.items()]
        parts += [f"{k} {v}" for k, v in (("spread", tensor.spread), ("conversion", tensor.conversion),
                                          ("waiting", tensor.waiting))
                  if v != {"spread": "entry", "conversion": "exp", "waiting": "memoryless"}[k]]
        if not np.allclose(np.asarray(tensor.reset).reshape(-1, 4, 4)[0], _reset_matrix("sterilize", [])):
            parts.append("reset response changed")
        labels.append(", ".join(parts) or "fiducial (Table 2)")
    return labels
