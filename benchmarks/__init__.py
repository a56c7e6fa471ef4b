"""Benchmarks of the ghz_jax kernels against a plain NumPy implementation of the same model.

Run ``python -m benchmarks`` (``--quick`` for a short check); see benchmarks/README.md.
Modules: :mod:`~benchmarks.plan` (what is measured), :mod:`~benchmarks.worker` (one
configuration, measured in a fresh process), :mod:`~benchmarks.report` (table and JSON),
:mod:`~benchmarks.numpy_reference` (the NumPy baseline).
"""
