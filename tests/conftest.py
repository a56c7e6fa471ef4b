"""Shared test set-up.

JAX is started here, before any test runs, so that the whole session sees JAX's default device
set: ``ghz-jax run`` asks for one CPU device per core when it is the first thing to start JAX
(``ghz_jax.cli._use_cpu_devices``), which would otherwise make the device count depend on test
order. Tests of several devices run in their own interpreters (``tests/test_sharding.py``).

Whole stored programs (``ghz_jax.ensemble.StoredProgram``) are off for the suite, subprocesses
included: every commit changes the package's source, hence every stored program's key, and a
miss compiles afresh without JAX's cache, which the suite's many runs of one setting share
(3 min of the suite). ``tests/ensemble/test_compile.py`` turns them on where it tests them."""

import os

import jax

os.environ["GHZ_JAX_STORED_PROGRAMS"] = "off"

jax.devices()
