"""Compiled programs kept between processes, so that a second run of the same setting starts
fast: JAX's persistent compilation cache for every program, and the ensemble's own programs
stored whole (:class:`StoredProgram`), which also skips their tracing and lowering."""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
from pathlib import Path

import jax

from ..kernels import cache_folder, native_library
from ._checkpoint import write_atomically

#: Environment variable naming the cache folder, or ``off`` to use none.
CACHE_ENV = "GHZ_JAX_CACHE_DIR"
#: Environment variable: ``off`` keeps JAX's cache but stores no whole programs
#: (:class:`StoredProgram`).
STORE_ENV = "GHZ_JAX_STORED_PROGRAMS"


def default_cache_dir() -> Path:
    """``$GHZ_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/ghz_jax/jax``, else
    ``~/.cache/ghz_jax/jax``."""
    return cache_folder(CACHE_ENV, "jax")


def use_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Keep compiled XLA programs on disk in ``path`` (default :func:`default_cache_dir`) and
    reuse them in later processes; ``GHZ_JAX_CACHE_DIR=off`` turns it off. Results are
    bitwise the same with or without it; only compilation is skipped. Call it before the
    first computation (``ghz-jax run`` does, unless ``--no-compile-cache``); the ensemble's
    programs are then also stored whole in ``<folder>/ghz_jax_programs`` (:class:`StoredProgram`;
    ``GHZ_JAX_STORED_PROGRAMS=off`` keeps JAX's cache alone). Like JAX's cache, the folder
    holds executables that are loaded as they are: keep it private to the user. Returns the
    folder, or ``None`` when off or when JAX already has a cache folder of its own."""
    if os.environ.get(CACHE_ENV, "").lower() == "off":
        return None
    if jax.config.jax_compilation_cache_dir is not None:
        return None  # the user's own setting wins
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # an unwritable cache only costs compile time
    jax.config.update("jax_compilation_cache_dir", str(folder))
    global _store
    _store = None if os.environ.get(STORE_ENV, "").lower() == "off" else folder / "ghz_jax_programs"
    # Cache every program, however small or quick to compile: a run compiles a dozen small
    # ones besides its step loop, and together they cost seconds.
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


# ----------------------------------------------------------------------------- stored programs
#: Folder of the ensemble programs' stored executables, set by :func:`use_compilation_cache`.
_store: Path | None = None
#: Stored-executable file layout; a file of another format is recompiled and replaced.
_FORMAT = "ghz_jax-program-1"


@functools.cache
def _source_digest() -> str:
    """SHA-256 of every module and native source of the package: a stored program is the code
    that made it."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]
    for path in sorted([*root.rglob("*.py"), *root.rglob("*.cc")]):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _environment() -> list:
    """What besides the setting shapes a compiled program: the code, JAX, XLA flags, every JAX
    option, the devices, and whether the native forcing change is loaded (a program calls it
    by name: :mod:`ghz_jax.kernels._native`)."""
    import jaxlib

    devices = [(d.platform, d.device_kind, d.id, d.process_index) for d in jax.devices()]
    options = sorted((k, repr(v)) for k, v in jax.config.values.items())
    return [_FORMAT, _source_digest(), jax.__version__, jaxlib.__version__,
            os.environ.get("XLA_FLAGS", ""), options, devices, native_library()]


def _signature(leaves) -> tuple:
    """Type, shape, weak type and placement of every argument leaf."""
    return tuple((str(x.dtype), tuple(x.shape), bool(getattr(x, "weak_type", False)),
                  repr(x.sharding)) for x in leaves)


#: Most stored executables kept (least recently used dropped): ≈ 4 MB per setting at ``quick``.
MAX_STORED = 64


def _compile_afresh(jitted, args):
    """``(compiled, fresh)``: ``jitted`` compiled for ``args`` by XLA itself, not loaded from
    JAX's persistent cache, whose executables serialize without their machine code on XLA:CPU
    (JAX 0.10: the copy fails with "Function … not found" in the next process). The
    ``xla_embed_ir_in_executable`` option, set to its default (no change to the code), gives
    the compile a cache key of its own, and the minimum compile time is raised meanwhile so that
    JAX never stores under that key; ``fresh`` is False if a cache hit happened all the same."""
    hits = []

    def count(event: str, **_) -> None:
        hits.extend([event] if event == "/jax/compilation_cache/cache_hits" else [])

    option = "jax_persistent_cache_min_compile_time_secs"
    before = getattr(jax.config, option)
    jax.monitoring.register_event_listener(count)
    jax.config.update(option, float("inf"))
    try:
        compiled = jitted.lower(*args).compile({"xla_embed_ir_in_executable": False})
    finally:
        jax.config.update(option, before)
        jax.monitoring.unregister_event_listener(count)
    return compiled, not hits


def _save(path: Path, compiled) -> None:
    """Store ``compiled`` at ``path`` (atomically), keeping the :data:`MAX_STORED` most recent."""
    from jax.experimental import serialize_executable

    payload, _, out_tree = serialize_executable.serialize(compiled)
    # The input tree comes from the call's own arguments (a pickled equinox tree does not
    # unflatten: its field sentinel is not preserved); the output tree must survive pickling.
    pickle.loads(pickle.dumps(out_tree)).unflatten([0] * out_tree.num_leaves)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, pickle.dumps({"format": _FORMAT, "executable": payload,
                                         "out_tree": out_tree}), "a stored program")
    kept = sorted(path.parent.glob("*.pkl"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in kept[MAX_STORED:]:
        old.unlink(missing_ok=True)


class StoredProgram:
    """A jitted function whose compiled executables also outlive the process.

    While :func:`use_compilation_cache` has set a folder, the first call with given argument
    types loads the executable stored for them (skipping tracing, lowering and compiling; JAX's
    own cache skips only the compiling: ≈ 2.7 s of a second ``quick`` run) or compiles it and
    stores it (``jax.experimental.serialize_executable``). The key is the SHA-256 of
    ``setting()`` (all the closure depends on), the static arguments, the argument types and
    placements, the package's source, the JAX version and options, XLA flags and the devices,
    so that a changed input is a new program, never a stale one. An unreadable, damaged or
    foreign file is compiled afresh and replaced. Without a folder, or under a JAX
    transformation, calls go straight to ``jitted``. Results are bitwise those of ``jitted``.

    Args:
        jitted: the ``jax.jit`` function.
        name: what the program is (part of the key and of the file name).
        setting: ``() → str``, a complete description of what ``jitted`` closes over; called
            once, on the first stored call.
        static_argnums: ``jitted``'s static positional arguments.

    Attributes:
        loads: executables loaded from the folder so far (for diagnostics and tests).
        compiles: executables compiled (and stored) so far.
    """

    def __init__(self, jitted, name: str, setting, static_argnums: tuple[int, ...] = ()):
        self.jitted, self.name, self._setting = jitted, name, setting
        self.static_argnums = static_argnums
        self.loads = self.compiles = 0
        self._base: str | None = None
        self._executables: dict = {}

    def __call__(self, *args):
        store = _store
        dynamic = tuple(a for i, a in enumerate(args) if i not in self.static_argnums)
        leaves, tree = jax.tree.flatten(dynamic)
        if store is None or any(isinstance(x, jax.core.Tracer) for x in leaves):
            return self.jitted(*args)
        call = (tuple(repr(args[i]) for i in self.static_argnums), tree, _signature(leaves))
        if call not in self._executables:  # hashed (and the file read) once per argument types
            if self._base is None:
                self._base = json.dumps([self.name, self._setting(), _environment()], default=str)
            key = hashlib.sha256(json.dumps([self._base, call[0], str(tree), call[2]],
                                            default=str).encode()).hexdigest()
            self._executables[call] = self._load(store / f"{self.name}-{key[:40]}.pkl", args, tree)
        return self._executables[call](*dynamic)

    def _load(self, path: Path, args, tree):
        """The executable stored at ``path``, else a fresh compile, stored there."""
        from jax.experimental import serialize_executable

        try:
            with open(path, "rb") as f:
                record = pickle.load(f)
            if record["format"] == _FORMAT:
                in_tree = jax.tree.structure((tree.unflatten([0] * tree.num_leaves), {}))
                compiled = serialize_executable.deserialize_and_load(
                    record["executable"], in_tree, record["out_tree"])
                os.utime(path)  # recently used
                self.loads += 1
                return compiled
        except Exception:  # noqa: BLE001 — absent, damaged, foreign: compile afresh
            pass
        compiled, fresh = _compile_afresh(self.jitted, args)
        self.compiles += 1
        if fresh:
            try:
                _save(path, compiled)
            except Exception:  # noqa: BLE001 — not storable, or no room: only costs compile time
                pass
        return compiled
