"""Structured validation errors of the model's constructors.

Every constructor of the model (``Geometry``, ``Habitability``, ``InputCurve``, ``Galaxy``,
``Resets``, ``TransitionTensor``) and :class:`ghz_jax.ensemble.RunSpec` checks its values and
raises one :class:`ParameterError` listing every :class:`Problem` it found. A problem names the
parameter it concerns the way the object does (an argument, a field, or a tensor element such as
``"P_134"``), so a caller that knows where the values came from (the configuration,
:mod:`ghz_jax.io`) can point at its own names for them by a table, not by reading the wording.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np


def _shown(value: Any) -> str:
    """``repr`` of a value with NumPy scalars as plain Python numbers (``-1.0``, not
    ``np.float64(-1.0)``)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (list, tuple)):
        items = [_shown(v) for v in value]
        if isinstance(value, list):
            return "[" + ", ".join(items) + "]"
        return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"
    return repr(value)


@dataclass(frozen=True)
class Problem:
    """One bad value: which parameter, what is wrong with it and what would be allowed.

    Attributes:
        param: the parameter as the object names it: an argument or field (``"cells_per_kpc"``,
            ``"sn_rate"``, ``"runs"``), a tensor element (``"P_134"``), an item of a sequence
            argument (``"tensors[1]"``) or, for an :class:`~ghz_jax.model.InputCurve`, the
            curve's name (``"sfr"``, ``"feh"``: the quantity the table holds).
        message: what is wrong, in words, without the parameter's name, e.g.
            ``"must be finite and > 0"``; it states the allowed values too.
        value: the offending value (for a tensor element, the offending ``τ``, ``δτ`` or
            probability, in the unit the message names).
        allowed: the allowed values, short, e.g. ``"finite, > 0"`` or ``"[0, 1]"``.
        source: the file the value was read from, ``""`` for none.
        show_value: whether the human line shows ``param = value`` (``False`` where the
            message already quotes the value, with its unit).
    """

    param: str
    message: str
    value: Any = None
    allowed: str = ""
    source: str = ""
    show_value: bool = True

    def line(self, name: str | None = None) -> str:
        """The problem in one line, led by ``name`` (default: :attr:`param`).

        ``"cells_per_kpc = -1.0: must be finite and > 0"``, or with a file,
        ``"sfr (sfr.csv): data row 2 is not two numbers: '1,2,3'"``. A caller passes its own
        name for the parameter (a TOML key) to get the same line in its terms.
        """
        lead = self.param if name is None else name
        if self.show_value:
            lead += f" = {_shown(self.value)}"
        if self.source:
            lead += f" ({self.source})"
        return f"{lead}: {self.message}"

    def __str__(self) -> str:
        return self.line()


class ParameterError(ValueError):
    """Bad values given to a model constructor: the object kind and every problem found.

    A ``ValueError``, so ``except ValueError`` keeps catching it. ``str(err)`` is the problem's
    line (:meth:`Problem.line`) or, for several, a header ``"invalid <kind>:"`` and one indented
    line each.

    Attributes:
        kind: the kind of object being built: ``"Geometry"``, ``"Habitability"``,
            ``"InputCurve"``, ``"Galaxy"``, ``"Resets"``, ``"TransitionTensor"`` or
            ``"RunSpec"``.
        problems: every :class:`Problem` found, in the order checked (at least one).
        namespace: written before each parameter in the human lines, e.g. ``"run."`` for
            :class:`~ghz_jax.ensemble.RunSpec`, whose fields are the ``[run]`` keys of the
            configuration; ``""`` for none. Never part of :attr:`Problem.param`.
    """

    def __init__(self, kind: str, problems: Problem | Iterable[Problem], namespace: str = ""):
        problems = (problems,) if isinstance(problems, Problem) else tuple(problems)
        if not problems:
            raise TypeError("ParameterError needs at least one Problem")
        self.kind = kind
        self.problems: tuple[Problem, ...] = problems
        self.namespace = namespace
        super().__init__(self._text())

    def lines(self) -> list[str]:
        """One line per problem, each led by its (namespaced) parameter."""
        return [p.line(self.namespace + p.param) for p in self.problems]

    def _text(self) -> str:
        lines = self.lines()
        if len(lines) == 1:
            return lines[0]
        return f"invalid {self.kind}:\n  " + "\n  ".join(lines)

    @property
    def params(self) -> tuple[str, ...]:
        """The parameters of all problems, in order (a parameter may appear twice)."""
        return tuple(p.param for p in self.problems)

    @property
    def param(self) -> str:
        """The first problem's parameter."""
        return self.problems[0].param

    @property
    def message(self) -> str:
        """The first problem's message."""
        return self.problems[0].message

    @property
    def value(self) -> Any:
        """The first problem's offending value."""
        return self.problems[0].value

    @property
    def allowed(self) -> str:
        """The first problem's allowed values."""
        return self.problems[0].allowed

    def __reduce__(self):
        # Rebuilt from its parts (the default would call __init__ with the message alone).
        return (type(self), (self.kind, self.problems, self.namespace))
