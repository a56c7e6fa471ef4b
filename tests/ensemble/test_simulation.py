"""Tests of ghz_jax.simulation: reproducibility, batching, chunking, checkpoints, outputs.

Everything here must hold bitwise: the same keys give the same history whatever the batching,
chunking or interruption (docs/model.md §6; RunSpec docs)."""

import jax
import numpy as np
import pytest

import ghz_jax.ensemble as sim
import ghz_jax.ensemble._driver as driver
from ghz_jax import Galaxy, Geometry, Resets, RunSpec, TransitionTensor, simulate, stack
from ghz_jax.model import INERT
from helpers import assert_same_ensemble

KERNELS = ["clock", "exact"]
SLOW = pytest.mark.slow
T_NOW = 63
EPOCHS = (0, 21, 63)
CHUNK = 21  # reference chunking: every chunk has the same length (one compilation)


@pytest.fixture(scope="module", autouse=True)
def compilation_cache(tmp_path_factory):
    """Share compiled chunks between the many simulate() calls of this module.

    Each call builds fresh jitted functions, so without a persistent cache every call pays
    the full XLA compilation (~5 s); the HLO is identical, so a cache hit is exact."""
    cfg = jax.config
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    old = {k: getattr(cfg, k) for k in names}
    if old["jax_compilation_cache_dir"] is not None:  # someone else's cache: leave it alone
        yield
        return
    cfg.update("jax_compilation_cache_dir", str(tmp_path_factory.mktemp("jax_cache")))
    cfg.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    yield
    for k, v in old.items():
        cfg.update(k, v)
    try:  # let the cache re-initialise from the restored settings (private API, best effort)
        from jax._src import compilation_cache

        compilation_cache.reset_cache()
    except Exception:
        pass


@pytest.fixture(scope="module")
def galaxy():
    return Galaxy(Geometry(cells_per_kpc=3), t_now=T_NOW)  # 60×60 box, V0 ≈ 1 800


def fast_tensor(col=4.0):
    """Short timescales (Myr) so that every state and event type occurs within 63 steps."""
    return TransitionTensor.from_timescales(
        {"P_010": (8.0, 4.0), "P_120": (8.0, 4.0), "P_230": (6.0, 3.0), "P_134": (col, 1.0),
         "P_234": (col, 1.0), "P_310": (25.0, 5.0)},
        unit="Myr",
    )


RESETS = Resets(sn_rate=2e-3, grb_rate=2e-3, grb_radius_kpc=0.7)  # GRB disc of 2 cells radius


def run(galaxy, spec, tensor=None, **kw):
    return simulate(galaxy, fast_tensor() if tensor is None else tensor, RESETS, spec,
                    progress=False, **kw)


def spec(**kw):
    base = dict(runs=3, seed=11, chunk_steps=CHUNK, snapshot_epochs=EPOCHS)
    base.update(kw)
    return RunSpec(**base)


@pytest.fixture(scope="module")
def references(galaxy):
    """Lazily built uninterrupted 3-run reference ensemble of each kernel."""
    cache = {}

    def get(kernel):
        if kernel not in cache:
            cache[kernel] = run(galaxy, spec(kernel=kernel))
        return cache[kernel]

    return get


@pytest.fixture(params=KERNELS)
def reference(request, references):
    return request.param, references(request.param)


# --------------------------------------------------------------------------- reproducibility
def test_reference_is_not_trivial(reference, galaxy):
    _, ens = reference
    c = ens.census
    assert c.shape == (1, 3, T_NOW + 1, 4)
    assert np.all(c[:, :, :, 3].max(-1) > 0)  # TCs arise in every run
    assert not np.array_equal(c[0, 0], c[0, 1])  # runs differ


def test_same_seed_same_census_different_seed_differs(reference, galaxy):
    kernel, ens = reference
    again = run(galaxy, spec(kernel=kernel))
    assert_same_ensemble(ens, again)
    other = run(galaxy, spec(kernel=kernel, seed=12))
    assert not np.array_equal(ens.census, other.census)


@pytest.mark.parametrize("kernel", ["clock", pytest.param("exact", marks=SLOW)])
def test_batched_runs_equal_single_runs(references, galaxy, kernel):
    ens = references(kernel)
    for r in range(3):
        one = run(galaxy, spec(kernel=kernel, runs=1, first_run=r))
        np.testing.assert_array_equal(one.census[:, 0], ens.census[:, r], err_msg=f"run {r}")
        for e in EPOCHS:
            for k in ("lattice", "tc_age"):
                np.testing.assert_array_equal(one.snapshots[e][k][:, 0], ens.snapshots[e][k][:, r])


# Each new chunk length or batch shape costs one XLA compilation (~5 s on 2 cores): the
# default suite checks the default kernel ("clock") at chunk 7 (bounds 7, 14, 21, ...);
# chunk 50 (bounds 21, 50, 63), 1000 (bounds at the epochs only) and the exact kernel are
# in the slow suite (-m slow).
@pytest.mark.parametrize(
    "kernel, chunk",
    [("clock", 7),
     pytest.param("clock", 50, marks=SLOW), pytest.param("clock", 1000, marks=SLOW),
     pytest.param("exact", 7, marks=SLOW), pytest.param("exact", 50, marks=SLOW),
     pytest.param("exact", 1000, marks=SLOW)],
)
def test_chunk_size_changes_nothing(references, galaxy, kernel, chunk):
    ens = references(kernel)  # chunk_steps = 21
    assert_same_ensemble(ens, run(galaxy, spec(kernel=kernel, chunk_steps=chunk)))


# --------------------------------------------------------------------------- checkpoints
class _Interrupt:
    """Wrap make_ensemble_fns so that ``advance`` raises KeyboardInterrupt when chunk ``n + 1``
    starts. A chunk calls ``advance`` once per slot (all with its first step ``t0``), so the
    chunks are counted by ``t0``; ``calls`` is the number of chunks let through."""

    def __init__(self, monkeypatch, after):
        self.calls, self.after, self.t0 = 0, after, None
        real = driver.make_ensemble_fns

        def patched(*args, **kwargs):
            init, advance = real(*args, **kwargs)

            def advance_or_stop(*a, **k):
                if int(a[3]) != self.t0:
                    if self.calls >= self.after:
                        raise KeyboardInterrupt("test interrupt")
                    self.calls, self.t0 = self.calls + 1, int(a[3])
                return advance(*a, **k)

            return init, advance_or_stop

        monkeypatch.setattr(driver, "make_ensemble_fns", patched)
        monkeypatch.setattr(driver, "DEFAULT_PROGRAMS", sim.ProgramCache(0))  # build afresh


def test_resumed_run_equals_uninterrupted(reference, galaxy, tmp_path, monkeypatch):
    kernel, ens = reference
    path = tmp_path / "ckpt.h5"
    s = spec(kernel=kernel)  # chunks end at 21, 42, 63
    with monkeypatch.context() as m:
        stopper = _Interrupt(m, after=2)
        with pytest.raises(KeyboardInterrupt):
            run(galaxy, s, checkpoint=path)
        assert stopper.calls == 2
    assert path.exists()  # saved after the second chunk (t = 42)
    resumed = run(galaxy, s, checkpoint=path)
    assert_same_ensemble(ens, resumed)
    assert not path.exists()  # removed on completion
    # Interrupt right after a snapshot epoch (t = 21): the snapshot is restored from the file.
    with monkeypatch.context() as m:
        _Interrupt(m, after=1)
        with pytest.raises(KeyboardInterrupt):
            run(galaxy, s, checkpoint=path)
    resumed = run(galaxy, s, checkpoint=path)
    assert_same_ensemble(ens, resumed)
    assert np.shares_memory(resumed.to_xarray()["lattice"].values, resumed.snapshots[EPOCHS[0]]["lattice"])


def test_checkpoint_of_other_config_is_refused(galaxy, tmp_path, monkeypatch):
    path = tmp_path / "ckpt.h5"
    s = spec(runs=1)
    with monkeypatch.context() as m:
        _Interrupt(m, after=1)
        with pytest.raises(KeyboardInterrupt):
            run(galaxy, s, checkpoint=path)
    assert path.exists()
    with pytest.raises(ValueError, match="different configuration"):
        run(galaxy, spec(runs=1, seed=99), checkpoint=path)
    with pytest.raises(ValueError, match="different configuration"):
        run(galaxy, s, tensor=fast_tensor(col=5.0), checkpoint=path)
    assert path.exists()  # a refused checkpoint is left alone


# --------------------------------------------------------------------------- memory guard
def test_memory_estimate_refuses_before_any_work(galaxy, monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("work started before the memory check")

    monkeypatch.setattr(driver, "make_ensemble_fns", no_work)
    with pytest.raises(MemoryError, match="GiB"):
        run(galaxy, spec(), memory_limit_bytes=1)
    est = sim.memory_estimate(galaxy, sim.as_batch(fast_tensor()), spec())
    assert est["total"] == sum(v for k, v in est.items() if k != "total") > 0
    # Scales with the number of runs.
    big = sim.memory_estimate(galaxy, sim.as_batch(fast_tensor()), spec(runs=30))
    assert big["state"] == 10 * est["state"]


# --------------------------------------------------------------------------- outputs
def test_census_rows_sum_to_v0(reference, galaxy):
    _, ens = reference
    assert ens.V0 == galaxy.geometry.V0
    assert np.all(ens.census.sum(-1) == galaxy.geometry.V0)
    np.testing.assert_array_equal(ens.census[:, :, 0], [[[galaxy.geometry.V0, 0, 0, 0]] * 3])
    np.testing.assert_allclose(ens.v_over_v0, ens.census[..., 3] / galaxy.geometry.V0)


def test_snapshots(reference, galaxy):
    _, ens = reference
    assert sorted(ens.snapshots) == list(EPOCHS)
    act = galaxy.geometry.active
    for e in EPOCHS:
        lat, age = ens.snapshots[e]["lattice"], ens.snapshots[e]["tc_age"]
        assert lat.dtype == np.uint8 and lat.shape == (1, 3) + galaxy.geometry.shape
        assert age.shape == lat.shape and np.issubdtype(age.dtype, np.integer)
        tc = lat == 3
        assert np.all(age[~tc] == -1)
        assert np.all((age[tc] >= 0) & (age[tc] <= e))
        assert np.all(lat[..., ~act] == INERT)
        # The snapshot's own census is the census at that step.
        counts = np.stack([(lat == s).sum((-1, -2)) for s in range(4)], -1)
        np.testing.assert_array_equal(counts, ens.census[:, :, e])
    assert np.any(ens.snapshots[T_NOW]["lattice"] == 3)
    # Written in place into one array per variable, which the dataset takes whole (no copy).
    ds = ens.to_xarray()
    for name in ("lattice", "tc_age"):
        whole = ds[name].values
        for i, e in enumerate(sorted(EPOCHS)):
            assert np.shares_memory(whole, ens.snapshots[e][name])
            np.testing.assert_array_equal(whole[:, :, i], ens.snapshots[e][name])


def test_batched_tensor_points(references, galaxy):
    a, b = fast_tensor(col=4.0), fast_tensor(col=8.0)
    ens = run(galaxy, spec(kernel="clock"), tensor=stack([a, b]))
    assert ens.census.shape == (2, 3, T_NOW + 1, 4)
    assert ens.snapshots[21]["lattice"].shape == (2, 3) + galaxy.geometry.shape
    assert ens.snapshots[21]["tc_age"].shape == (2, 3) + galaxy.geometry.shape
    assert not np.array_equal(ens.census[0], ens.census[1])
    assert np.all(ens.census.sum(-1) == galaxy.geometry.V0)
    # Point 0 is exactly the single-tensor reference run of a (same run keys for every point).
    np.testing.assert_array_equal(ens.census[:1], references("clock").census)
    np.testing.assert_array_equal(
        ens.snapshots[T_NOW]["lattice"][:1], references("clock").snapshots[T_NOW]["lattice"]
    )


@pytest.mark.parametrize("kernel", ["clock", pytest.param("exact", marks=SLOW)])
def test_vectorised_batching_equals_one_by_one(galaxy, kernel):
    """``batching = "vmap"`` (one vectorised program) and ``"map"`` (members one after another,
    the CPU default) draw the same numbers per member: two tensor points × 3 runs agree bitwise."""
    tensors = stack([fast_tensor(col=4.0), fast_tensor(col=8.0)])
    one_by_one = run(galaxy, spec(kernel=kernel, batching="map"), tensor=tensors)
    vectorised = run(galaxy, spec(kernel=kernel, batching="vmap"), tensor=tensors)
    assert_same_ensemble(one_by_one, vectorised)
    assert sim.resolve_batching("auto", "cpu") == "map"
    assert sim.resolve_batching("auto", "gpu") == "vmap"


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"batching": "loop"}, "run.batching"),
        ({"runs": 0}, "run.runs"),
        ({"runs": 2.5}, "run.runs"),
        ({"chunk_steps": 0}, "run.chunk_steps"),
        ({"seed": -1}, "run.seed"),
        ({"first_run": -3}, "run.first_run"),
        ({"kernel": "fast"}, "run.kernel"),
    ],
)
def test_bad_runspec_values_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        RunSpec(**kwargs)


def test_epochs_beyond_t_now_are_refused(galaxy, monkeypatch):
    monkeypatch.setattr(driver, "make_ensemble_fns", lambda *a, **k: pytest.fail("work started"))
    with pytest.raises(ValueError, match="snapshot_epochs"):
        run(galaxy, spec(snapshot_epochs=(21, T_NOW + 1)))
    with pytest.raises(ValueError, match="snapshot_epochs"):
        run(galaxy, spec(snapshot_epochs=(-1,)))
