"""The event kernel's forcing change in C++, built on first use (docs/model.md §10.4).

A forcing change updates the clock record and slot of each of the 8 neighbours of every cell
that enters or leaves the forcing state: two random cache lines per neighbour. As XLA
operations (a gather, a scatter, a count added, a schedule) the lines are fetched several
times and one operation at a time; the C++ handler (``_forcing.cc``, an XLA FFI target on the
CPU) fetches every neighbour's lines ahead and updates each once, in the same float32
operations. The lattice, clocks and census are bitwise those of the XLA path (tests); the
calendar may hold its entries in another order, which no result depends on.

The library is compiled from the shipped source with the system's C++ compiler (``$CXX``, else
``c++``) against the FFI headers that jaxlib ships, once per source, compiler and jaxlib, into
``$GHZ_JAX_NATIVE_DIR`` (default ``$XDG_CACHE_HOME/ghz_jax/native`` or
``~/.cache/ghz_jax/native``), written atomically so that concurrent processes may share it.
``GHZ_JAX_NATIVE=off`` turns it off (read once per process, as is the build's outcome).
Without it (no compiler, a failed build, not a CPU) the event kernel runs the XLA path and,
on a CPU, says so once (:func:`forcing_change_available`)."""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp

#: Environment variable: ``off`` runs the event kernel's forcing changes in XLA.
NATIVE_ENV = "GHZ_JAX_NATIVE"
#: Environment variable naming the folder of built libraries.
NATIVE_DIR_ENV = "GHZ_JAX_NATIVE_DIR"
#: The FFI target's name.
TARGET = "ghz_jax_forcing_change"
SOURCE = Path(__file__).with_name("_forcing.cc")
#: No contraction into fused multiply-adds: the handler must round as XLA's CPU code does.
FLAGS = ("-O2", "-std=c++17", "-shared", "-fPIC", "-ffp-contract=off", "-w")


class NativeUnavailable(RuntimeError):
    """The native forcing change cannot be built or loaded here (the message says why)."""


def cache_folder(env: str, name: str) -> Path:
    """The package's per-user cache folder ``name``: ``$env``, else
    ``$XDG_CACHE_HOME/ghz_jax/<name>``, else ``~/.cache/ghz_jax/<name>`` (also the compiled
    programs' folder, :func:`ghz_jax.ensemble.default_cache_dir`)."""
    if os.environ.get(env):
        return Path(os.environ[env]).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ghz_jax" / name


def native_dir() -> Path:
    """``$GHZ_JAX_NATIVE_DIR``, else ``$XDG_CACHE_HOME/ghz_jax/native``, else
    ``~/.cache/ghz_jax/native``."""
    return cache_folder(NATIVE_DIR_ENV, "native")


def _compiler() -> tuple[str, str]:
    """The C++ compiler's path and its ``--version`` text."""
    name = os.environ.get("CXX") or "c++"
    path = shutil.which(name)
    if path is None:
        raise NativeUnavailable(f"no C++ compiler: {name!r} is not on PATH (set CXX to one)")
    try:
        version = subprocess.run([path, "--version"], capture_output=True, text=True,
                                 timeout=60).stdout
    except (OSError, subprocess.SubprocessError) as e:
        raise NativeUnavailable(f"the C++ compiler {path} does not run: {e}") from None
    return path, version


def _build(folder: Path) -> Path:
    """The library for this source, compiler and jaxlib in ``folder``, built if missing."""
    import jaxlib

    compiler, version = _compiler()
    include = jax.ffi.include_dir()
    digest = hashlib.sha256("\0".join(
        [SOURCE.read_text(), compiler, version, jaxlib.__version__, include, *FLAGS]).encode())
    lib = folder / f"forcing-{digest.hexdigest()[:20]}.so"
    if lib.exists():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".so.part")
    os.close(fd)
    try:
        try:
            done = subprocess.run([compiler, *FLAGS, f"-I{include}", str(SOURCE), "-o", tmp],
                                  capture_output=True, text=True, timeout=300)
        except subprocess.SubprocessError as e:  # e.g. past the timeout
            raise NativeUnavailable(f"{compiler} did not build {SOURCE.name}: {e}") from None
        if done.returncode != 0:
            raise NativeUnavailable(f"{compiler} failed to build {SOURCE.name}: "
                                    f"{done.stderr.strip()[-2000:]}")
        os.replace(tmp, lib)  # atomic: a concurrent build writes the same file
    finally:
        Path(tmp).unlink(missing_ok=True)
    return lib


@functools.cache
def _load() -> tuple[str | None, str]:
    """Build (if needed), load and register the library, once per process (a failure too, so
    that a broken compiler is not run again for every model): ``(file name, "")`` or
    ``(None, why not)``."""
    if os.environ.get(NATIVE_ENV, "").lower() == "off":
        return None, f"{NATIVE_ENV}=off"
    try:
        try:
            lib = _build(native_dir())
        except OSError:  # an unwritable folder: build into a private one of this process
            lib = _build(Path(tempfile.mkdtemp(prefix="ghz_jax_native_")))
        handle = ctypes.CDLL(str(lib))
    except (NativeUnavailable, OSError) as e:
        return None, str(e)
    jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(handle.GhzForcingChange),
                                platform="cpu")
    return lib.name, ""


def forcing_change_available() -> tuple[bool, str]:
    """``(True, library file)`` if the native forcing change runs here, else ``(False, why)``."""
    if jax.default_backend() != "cpu":
        return False, f"it runs on the CPU only (JAX's backend is {jax.default_backend()!r})"
    name, why = _load()
    return (True, name) if name else (False, why)


def native_library() -> str | None:
    """The library this process has loaded (its file name), or ``None`` (none yet, or none
    here): part of what a stored compiled program depends on."""
    return _load()[0] if _load.cache_info().currsize else None


def forcing_change(clock, slot, cells, fill, lost, nb, d, t, end):
    """The native forcing change of one run (or a batch, under ``vmap``).

    Args:
        clock: ``(N, 4)`` uint32 clock records; slot ``(N,)`` int32; cells ``(B, C)``, fill
            ``(B,)`` int32 and lost ``(B,)`` bool of the calendar: all updated (in place
            where XLA can).
        nb: ``(k M,)`` int32 the sources' neighbours (sentinel ``N``).
        d: ``(k,)`` int32 each source's change of the count, +1 or −1.
        t: the step; end: the calendar's first step after its window.

    Returns:
        The new ``(clock, slot, cells, fill, lost)``."""
    ok, why = forcing_change_available()
    if not ok:
        raise NativeUnavailable(why)
    state = (clock, slot, cells, fill, lost)
    call = jax.ffi.ffi_call(TARGET, [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in state],
                            input_output_aliases={i: i for i in range(len(state))},
                            vmap_method="broadcast_all")
    return call(*state, nb.astype(jnp.int32), d.astype(jnp.int32),
                jnp.stack([t, end]).astype(jnp.int32))
