"""A fast second run: one compiled program for every chunk length, and JAX's persistent
compilation cache switched on by ``ghz-jax run`` (issue: a researcher's first hour)."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ghz_jax as gj
import ghz_jax.ensemble._compile_cache as compile_cache
from ghz_jax.ensemble import CACHE_ENV, STORE_ENV, ProgramCache, StoredProgram, use_compilation_cache


def test_chunks_of_every_length_share_one_compiled_program():
    galaxy = gj.Galaxy(gj.Geometry(cells_per_kpc=2), t_now=50)
    programs = ProgramCache()
    # Chunks [0, 7), [7, 20), [20, 27), [27, 40), [40, 50): three lengths, and a resume would
    # add more; all must run the one program.
    spec = gj.RunSpec(runs=2, chunk_steps=20, snapshot_epochs=(7, 27))
    gj.simulate(galaxy, gj.fiducial(), gj.Resets(), spec, progress=False, programs=programs)
    (entry,) = programs._entries.values()
    assert entry.advance.compiled._cache_size() == 1


def test_compilation_cache_folder_and_switch(tmp_path, monkeypatch):
    monkeypatch.setattr(compile_cache, "_store", None)  # restored after the test
    monkeypatch.delenv(STORE_ENV, raising=False)
    monkeypatch.setenv(CACHE_ENV, "off")
    assert use_compilation_cache(tmp_path / "c") is None
    monkeypatch.delenv(CACHE_ENV)
    old = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert use_compilation_cache(tmp_path / "c") == tmp_path / "c"
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
        assert compile_cache._store == tmp_path / "c" / "ghz_jax_programs"
        jax.config.update("jax_compilation_cache_dir", None)
        monkeypatch.setenv(STORE_ENV, "off")  # JAX's cache alone
        assert use_compilation_cache(tmp_path / "c") == tmp_path / "c"
        assert compile_cache._store is None
        # Someone else's setting wins.
        assert use_compilation_cache(tmp_path / "d") is None
    finally:
        jax.config.update("jax_compilation_cache_dir", old)


# --------------------------------------------------------------------------- stored programs
@pytest.fixture
def store(tmp_path, monkeypatch):
    """A folder of stored programs for this test only."""
    folder = tmp_path / "programs"
    monkeypatch.setattr(compile_cache, "_store", folder)
    return folder


def toy(traces):
    """A jitted ``(x, k) → x·k + 1`` (``k`` static) that counts its traces in ``traces``."""

    def f(x, k):
        traces.append(1)
        return x * k + 1.0

    return jax.jit(f, static_argnums=1)


def test_a_stored_program_is_loaded_not_traced_and_gives_the_same_bits(store):
    traces, x = [], jnp.linspace(0.0, 1.0, 7, dtype=jnp.float32)
    first = StoredProgram(toy(traces), "toy", lambda: "setting A", static_argnums=(1,))
    expected = np.asarray(toy([])(x, 3))
    np.testing.assert_array_equal(first(x, 3), expected)
    assert (first.compiles, first.loads, len(traces), len(list(store.glob("toy-*.pkl")))) == (1, 0, 1, 1)
    again = StoredProgram(toy(traces), "toy", lambda: "setting A", static_argnums=(1,))
    np.testing.assert_array_equal(again(x, 3), expected)
    assert (again.compiles, again.loads, len(traces)) == (0, 1, 1)


@pytest.mark.parametrize("change", ["setting", "static", "shape", "dtype", "source"])
def test_anything_that_shapes_the_program_is_a_new_one(store, monkeypatch, change):
    x = jnp.ones(5, jnp.float32)
    StoredProgram(toy([]), "toy", lambda: "A", static_argnums=(1,))(x, 2)
    setting, k = ("B" if change == "setting" else "A"), (4 if change == "static" else 2)
    x = {"shape": jnp.ones(6, jnp.float32), "dtype": jnp.ones(5, jnp.int32)}.get(change, x)
    if change == "source":
        monkeypatch.setattr(compile_cache, "_source_digest", lambda: "edited")
    other = StoredProgram(toy([]), "toy", lambda: setting, static_argnums=(1,))
    np.testing.assert_array_equal(other(x, k), np.asarray(x) * k + 1.0)
    assert (other.compiles, other.loads, len(list(store.glob("toy-*.pkl")))) == (1, 0, 2)


def test_a_damaged_stored_program_is_compiled_afresh_and_replaced(store):
    x = jnp.arange(4, dtype=jnp.float32)
    StoredProgram(toy([]), "toy", lambda: "A", static_argnums=(1,))(x, 2)
    (path,) = store.glob("toy-*.pkl")
    path.write_bytes(path.read_bytes()[:100])
    fresh = StoredProgram(toy([]), "toy", lambda: "A", static_argnums=(1,))
    np.testing.assert_array_equal(fresh(x, 2), np.asarray(x) * 2 + 1.0)
    assert (fresh.compiles, fresh.loads) == (1, 0)
    reread = StoredProgram(toy([]), "toy", lambda: "A", static_argnums=(1,))
    reread(x, 2)
    assert (reread.compiles, reread.loads) == (0, 1)


def test_without_a_folder_or_under_a_transformation_calls_go_straight_to_jit(store, monkeypatch):
    x = jnp.ones(3, jnp.float32)
    traced = StoredProgram(toy([]), "toy", lambda: "A", static_argnums=(1,))
    assert jax.eval_shape(lambda y: traced(y, 2), x).shape == (3,)
    monkeypatch.setattr(compile_cache, "_store", None)
    traced(x, 2)
    assert (traced.compiles, traced.loads, store.exists()) == (0, 0, False)


# In a fresh interpreter with two CPU devices (the sharded programs of ghz-jax run): a tiny
# ensemble; prints its census digest and how the two programs were obtained.
STORED_RUN = r"""
import hashlib, json, sys
import jax
jax.config.update("jax_num_cpu_devices", 2)
import ghz_jax as gj
from ghz_jax.ensemble import ProgramCache, use_compilation_cache
if sys.argv[2] == "store":
    use_compilation_cache(sys.argv[1])
else:  # JAX's cache alone: it then holds these programs when the store first compiles them
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
programs = ProgramCache()
e = gj.simulate(gj.Galaxy(gj.Geometry(cells_per_kpc=2), t_now=40), gj.fiducial(), gj.Resets(),
                gj.RunSpec(runs=2, chunk_steps=25, snapshot_epochs=(40,)), progress=False,
                programs=programs)
(entry,) = programs._entries.values()
digest = hashlib.sha256(e.census.tobytes() + e.snapshots[40]["tc_age"].tobytes()).hexdigest()
print(json.dumps({"digest": digest, "compiles": entry.init.compiles + entry.advance.stored.compiles,
                  "loads": entry.init.loads + entry.advance.stored.loads}))
"""


def test_stored_programs_run_bitwise_in_the_next_process(tmp_path):
    """The failure this guards against shows only in a new process: an executable that JAX
    loaded from its own cache serializes without its machine code on XLA:CPU, and the next
    process then fails ("Function … not found"). So: JAX's cache first holds the programs,
    then the store compiles and keeps them, then a third process loads and runs them."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", STORE_ENV)}

    def run(mode):
        proc = subprocess.run([sys.executable, "-c", STORED_RUN, str(tmp_path / "cache"), mode],
                              env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    jax_only, stored, loaded = run("jax"), run("store"), run("store")
    assert (jax_only["compiles"], jax_only["loads"]) == (0, 0)
    assert (stored["compiles"], stored["loads"]) == (2, 0)
    assert (loaded["compiles"], loaded["loads"]) == (0, 2)
    assert jax_only["digest"] == stored["digest"] == loaded["digest"]
