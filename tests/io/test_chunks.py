"""Large variables compressed by threads (ghz_jax.io._chunks) give the file xarray writes alone:
the same datasets, attributes, chunks, filters and values."""

import io

import h5py
import numpy as np
import pytest
import xarray as xr

from ghz_jax.io import _chunks
from ghz_jax.io._results import _encoding


def _props(buf):
    out = {}
    with h5py.File(buf, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                attrs = {k: str(v) for k, v in obj.attrs.items() if k not in ("DIMENSION_LIST", "REFERENCE_LIST")}
                out[name] = (obj.dtype, obj.shape, obj.chunks, obj.compression, obj.compression_opts,
                             obj.shuffle, str(obj.fillvalue), attrs,
                             obj[...].tolist() if obj.dtype.kind == "O" else obj[...].tobytes())
        f.visititems(visit)
    return out


@pytest.fixture
def dataset():
    rng = np.random.default_rng(0)
    lat = rng.choice(np.array([0, 1, 3, 4], np.uint8), (1, 3, 2, 40, 50), p=[0.5, 0.3, 0.1, 0.1])
    age = np.where(lat == 3, rng.integers(0, 3000, lat.shape), -1).astype(np.int16)
    return xr.Dataset(
        {"census": (("point", "run", "t"), rng.integers(0, 9, (1, 3, 7)).astype(np.int32), {"units": "1"}),
         "lattice": (("point", "run", "epoch", "y", "x"), lat, {"long_name": "state"}),
         "tc_age": (("point", "run", "epoch", "y", "x"), age, {"units": "Myr"}),
         "v": (("point", "run", "epoch", "y", "x"), rng.random(lat.shape)),
         "w": (("point", "run", "epoch", "y", "x"), rng.random(lat.shape).astype(np.float32))},
        coords={"epoch": [10.0, 20.0], "label": ("point", ["fiducial"]), "y": np.arange(40.0), "x": np.arange(50.0)},
        attrs={"title": "t"})


def test_threaded_chunks_write_the_file_xarray_writes(dataset, monkeypatch):
    monkeypatch.setattr(_chunks, "LARGE", 1000)  # every snapshot variable is large here
    enc = _encoding(dataset)
    enc["v"] = {**enc["v"], "chunksizes": (1, 1, 1, 20, 50)}  # not whole (y, x) slabs: through HDF5
    enc["w"] = {}  # not chunked at all: through HDF5
    plain = io.BytesIO()
    dataset.to_netcdf(plain, engine="h5netcdf", encoding=enc)
    calls = []
    monkeypatch.setattr(_chunks.ThreadPoolExecutor, "map", lambda self, f, xs: calls.append(1) or map(f, xs))
    threaded = _chunks.netcdf_bytes(dataset, enc)
    assert len(calls) == 2  # lattice and tc_age went through the threads, v and w did not
    assert _props(plain) == _props(threaded)
    assert xr.open_dataset(threaded, engine="h5netcdf").identical(xr.open_dataset(plain, engine="h5netcdf"))
