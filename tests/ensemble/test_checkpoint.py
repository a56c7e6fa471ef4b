"""Checkpoints that prove themselves (issue #13, D1/D4/D15): a checksum over every stored
array and the configuration, the model's invariants on load, a refusal (never a resume) of a
damaged or foreign file, the final state kept on request, resume across a changed chunking."""

import h5py
import numpy as np
import pytest
from helpers import assert_same_ensemble

import ghz_jax.ensemble._checkpoint as ckpt
from ghz_jax import Galaxy, Geometry, Resets, RunSpec, TransitionTensor, simulate
from ghz_jax.model import ParameterError

T_NOW = 40
EPOCHS = (0, 20, 40)


@pytest.fixture(scope="module")
def galaxy():
    return Galaxy(Geometry(cells_per_kpc=2), t_now=T_NOW)  # 40×40 box, V0 = 816


def tensor():
    """Short timescales (Myr), so that the lattice changes within 40 steps."""
    return TransitionTensor.from_timescales(
        {"P_010": (8.0, 4.0), "P_120": (8.0, 4.0), "P_230": (6.0, 3.0), "P_134": (4.0, 1.0),
         "P_234": (4.0, 1.0), "P_310": (25.0, 5.0)}, unit="Myr")


def spec(**kw):
    return RunSpec(**{"runs": 2, "seed": 3, "chunk_steps": 20, "snapshot_epochs": EPOCHS, **kw})


def run(galaxy, s=None, **kw):
    return simulate(galaxy, tensor(), Resets(), spec() if s is None else s, progress=False, **kw)


@pytest.fixture(scope="module")
def reference(galaxy):
    return run(galaxy)


@pytest.fixture(scope="module")
def finished(galaxy, tmp_path_factory):
    """A checkpoint kept at the end of a run (``keep_checkpoint``): its path."""
    path = tmp_path_factory.mktemp("ck") / "ck.h5"
    run(galaxy, checkpoint=path, keep_checkpoint=True)
    return path


@pytest.fixture
def copy(finished, tmp_path):
    path = tmp_path / "ck.h5"
    path.write_bytes(finished.read_bytes())
    return path


def refused(galaxy, path, match):
    before = path.read_bytes()
    with pytest.raises(ParameterError, match=match) as e:
        run(galaxy, checkpoint=path)
    assert e.value.kind == "Checkpoint" and len(e.value.lines()) == 1
    assert "\n" not in str(e.value) and str(path) in str(e.value) and "remove" in str(e.value)
    assert path.read_bytes() == before  # refused, never resumed: the file is left alone


def test_kept_checkpoint_holds_the_final_state_and_resumes_to_the_result(galaxy, reference, copy):
    with h5py.File(copy, "r") as f:
        assert f.attrs["t_done"] == T_NOW and f.attrs["format"] == ckpt.FORMAT
        assert len(f.attrs["sha256"]) == 64
    assert_same_ensemble(reference, run(galaxy, checkpoint=copy))
    assert not copy.exists()  # removed on completion when not told to keep it


def _datasets(path):
    with h5py.File(path, "r") as f:
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
    return names


def test_every_stored_array_is_covered(finished):
    names = _datasets(finished)
    assert "state/lattice" in names and "census" in names and "snapshots/20/lattice" in names


@pytest.mark.parametrize("name", ["state/lattice", "state/t_int", "state/j_int", "state/r_f",
                                  "state/entered", "state/t_hab", "state/census", "state/u_run",
                                  "census", "snapshots/20/lattice", "snapshots/40/tc_age"])
def test_a_flipped_byte_in_any_array_is_refused(galaxy, copy, name):
    with h5py.File(copy, "r+") as f:
        if name not in f:
            pytest.skip(f"{name} is not stored by this kernel")
        a = f[name][...]
        if a.size == 0:
            pytest.skip(f"{name} is empty")
        raw = a.reshape(-1).view(np.uint8).copy()
        raw[raw.size // 2] ^= 0x01
        f[name][...] = raw.view(a.dtype).reshape(a.shape)
    refused(galaxy, copy, "checksum")


def test_a_flipped_byte_in_the_lattice_chunk_on_disk_is_refused(galaxy, copy):
    """The issue's repro: one byte of the file inside the stored (compressed) lattice chunk."""
    with h5py.File(copy, "r") as f:
        info = f["state/lattice"].id.get_chunk_info(0)
    data = bytearray(copy.read_bytes())
    data[info.byte_offset + info.size // 2] ^= 0xFF
    copy.write_bytes(bytes(data))
    refused(galaxy, copy, "damaged|checksum")


def test_invariants_are_checked_even_when_the_checksum_holds(galaxy, copy):
    """A state that breaks the model (lattice value 5) with a matching checksum: refused."""
    with h5py.File(copy, "r+") as f:
        lat = f["state/lattice"][...]
        lat[0, 0, 20, 20] = 5
        f["state/lattice"][...] = lat
        arrays = ckpt._read_all(f)
        f.attrs["sha256"] = ckpt._checksum(arrays, int(f.attrs["t_done"]), f.attrs["fingerprint"])
    refused(galaxy, copy, "lattice has values outside")


def test_census_not_summing_to_v0_is_refused(galaxy, copy):
    with h5py.File(copy, "r+") as f:
        cen = f["census"][...]
        cen[0, 1, 5, 0] += 1
        f["census"][...] = cen
        f.attrs["sha256"] = ckpt._checksum(ckpt._read_all(f), int(f.attrs["t_done"]), f.attrs["fingerprint"])
    refused(galaxy, copy, "V0")


@pytest.mark.parametrize("how", ["truncated", "garbage", "empty", "results"])
def test_unreadable_or_foreign_files_are_refused(galaxy, copy, tmp_path, reference, how):
    if how == "truncated":
        copy.write_bytes(copy.read_bytes()[:600])
    elif how == "garbage":
        copy.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(range(256)) * 8)
    elif how == "empty":
        copy.write_bytes(b"")
    else:
        from ghz_jax import io

        copy.unlink()
        io.save_results(reference, copy)
    refused(galaxy, copy, "not a ghz_jax checkpoint" if how == "results" else "cannot be read")


def test_resume_across_a_changed_chunking_is_bitwise_identical(galaxy, reference, tmp_path, monkeypatch):
    import ghz_jax.ensemble._driver as driver

    path = tmp_path / "ck.h5"
    save = driver._save_checkpoint

    def save_then_interrupt(*a, **k):
        save(*a, **k)
        raise KeyboardInterrupt

    monkeypatch.setattr(driver, "_save_checkpoint", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        run(galaxy, spec(chunk_steps=10), checkpoint=path)  # stops at t = 10
    monkeypatch.setattr(driver, "_save_checkpoint", save)
    with h5py.File(path, "r") as f:
        assert f.attrs["t_done"] == 10
    resumed = run(galaxy, spec(chunk_steps=20, batching="vmap"), checkpoint=path)
    assert_same_ensemble(reference, resumed)


def test_fingerprint_keeps_what_changes_results():
    g = Galaxy(Geometry(cells_per_kpc=2), t_now=T_NOW)
    base = ckpt._fingerprint(g, tensor(), Resets(), spec(), {"run": {"chunk_steps": 1, "batching": "map"}})
    same = ckpt._fingerprint(g, tensor(), Resets(), spec(chunk_steps=7, batching="vmap"),
                             {"run": {"chunk_steps": 9, "batching": "vmap"}, "output": {"path": "x"}})
    assert base == same
    for other in (spec(runs=3), spec(seed=4), spec(first_run=1), spec(kernel="exact"),
                  spec(snapshot_epochs=(0, 40))):
        assert ckpt._fingerprint(g, tensor(), Resets(), other, {}) != base
    assert ckpt._fingerprint(g, tensor(), Resets(sn_rate=1e-3), spec(), {}) != base
