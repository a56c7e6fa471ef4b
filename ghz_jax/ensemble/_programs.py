"""An explicit cache of compiled ensemble programs."""

from __future__ import annotations

from collections import OrderedDict
from typing import Callable, NamedTuple

from ..kernels import Model


class Programs(NamedTuple):
    """The compiled programs of one ensemble setting.

    ``init`` and ``advance`` (see :func:`~ghz_jax.ensemble.make_ensemble_fns`) and the
    kernel's run functions ``model``."""

    init: Callable
    advance: Callable
    model: Model


class ProgramCache:
    """Compiled ensemble programs, kept for reuse by repeated ensembles.

    Entries are keyed by everything they depend on: the setting, the tensor's structure, the
    kernel, the batching and the device mesh. Holds at most ``maxsize`` entries (each keeps its
    XLA executables alive), dropping the least recently used; :meth:`clear` empties it.

    :func:`~ghz_jax.ensemble.simulate` uses :data:`~ghz_jax.ensemble.DEFAULT_PROGRAMS` unless
    given another cache."""

    def __init__(self, maxsize: int = 8):
        if not (isinstance(maxsize, int) and maxsize >= 0):
            raise ValueError(f"maxsize = {maxsize!r}: must be an integer >= 0")
        self.maxsize = maxsize
        self._entries: OrderedDict = OrderedDict()

    def get(self, key, build: Callable[[], Programs]) -> Programs:
        """The entry for ``key`` (hashable), built by ``build()`` if absent."""
        if key in self._entries:
            self._entries.move_to_end(key)
            return self._entries[key]
        programs = build()
        if self.maxsize:
            self._entries[key] = programs
            while len(self._entries) > self.maxsize:
                self._entries.popitem(last=False)
        return programs

    def clear(self) -> None:
        """Drop every entry."""
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


#: The cache :func:`~ghz_jax.ensemble.simulate` uses by default: 8 settings.
DEFAULT_PROGRAMS = ProgramCache(maxsize=8)
