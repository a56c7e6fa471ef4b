"""Shared test set-up.

JAX is started here, before any test runs, so that the whole session sees JAX's default device
set: ``ghz-jax run`` asks for one CPU device per core when it is the first thing to start JAX
(``ghz_jax.cli._use_cpu_devices``), which would otherwise make the device count depend on test
order. Tests of several devices run in their own interpreters (``tests/test_sharding.py``).

The suite runs in two worker processes (``-n 2`` in ``pyproject.toml``), and every test, worker
and ``ghz-jax`` subprocess shares one persistent compilation cache: the user's
(``ghz_jax.ensemble.default_cache_dir``, normally ``~/.cache/ghz_jax/jax``), or the folder
named by ``GHZ_JAX_CACHE_DIR``. Most of the suite's time is compiling, so a second run on the
same machine is much faster than the first; the results are bitwise the same either way.

Whole stored programs (``ghz_jax.ensemble.StoredProgram``) are off for the suite, subprocesses
included: every commit changes the package's source, hence every stored program's key, and a
miss compiles afresh without JAX's cache, which the suite's many runs of one setting share.
``tests/ensemble/test_compile.py`` turns them on where it tests them."""

import os

import jax

from ghz_jax.ensemble import CACHE_ENV, STORE_ENV, use_compilation_cache

os.environ[STORE_ENV] = "off"
_folder = use_compilation_cache()
if _folder is not None:
    os.environ[CACHE_ENV] = str(_folder)  # the subprocesses' too

jax.devices()
