"""Shared test set-up.

JAX is started here, before any test runs, so that the whole session sees JAX's default device
set: ``ghz-jax run`` asks for one CPU device per core when it is the first thing to start JAX
(``ghz_jax.cli._use_cpu_devices``), which would otherwise make the device count depend on test
order. Tests of several devices run in their own interpreters (``tests/test_sharding.py``)."""

import jax

jax.devices()
