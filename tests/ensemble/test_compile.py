"""A fast second run: one compiled program for every chunk length, and JAX's persistent
compilation cache switched on by ``ghz-jax run`` (issue: a researcher's first hour)."""

import jax

import ghz_jax as gj
from ghz_jax.ensemble import CACHE_ENV, ProgramCache, use_compilation_cache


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
    monkeypatch.setenv(CACHE_ENV, "off")
    assert use_compilation_cache(tmp_path / "c") is None
    monkeypatch.delenv(CACHE_ENV)
    old = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert use_compilation_cache(tmp_path / "c") == tmp_path / "c"
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
        # Someone else's setting wins.
        assert use_compilation_cache(tmp_path / "d") is None
    finally:
        jax.config.update("jax_compilation_cache_dir", old)
