"""JAX's persistent compilation cache, so that a second run of the same setting starts fast."""

from __future__ import annotations

import os
from pathlib import Path

import jax

#: Environment variable naming the cache folder, or ``off`` to use none.
CACHE_ENV = "GHZ_JAX_CACHE_DIR"


def default_cache_dir() -> Path:
    """``$GHZ_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/ghz_jax/jax``, else
    ``~/.cache/ghz_jax/jax``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ghz_jax" / "jax"


def use_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Keep compiled XLA programs on disk in ``path`` (default :func:`default_cache_dir`) and
    reuse them in later processes; ``GHZ_JAX_CACHE_DIR=off`` turns it off. Results are
    bitwise the same with or without it; only compilation is skipped. Call it before the
    first computation (``ghz-jax run`` does, unless ``--no-compile-cache``). Returns the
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
    # Cache every program, however small or quick to compile: a run compiles a dozen small
    # ones besides its step loop, and together they cost seconds.
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder
