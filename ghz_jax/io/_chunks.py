"""Large variables compressed by threads (docs/model.md §12.2).

xarray lays out the netCDF file as always (dimensions, attributes, chunking and filters); only
the data of a variable of at least :data:`LARGE` bytes is written differently: its chunks are
shuffled and zlib-compressed by a pool of threads (zlib releases the GIL), then handed to
HDF5 as finished chunks (``write_direct_chunk``). Every value, attribute and filter setting of
the file is the one xarray writes alone (``tests/io/test_chunks.py``). HDF5 compresses on one
core: the paper preset's snapshots (1.3 GB) took 8.8 s there.
"""

from __future__ import annotations

import io
import os
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from xarray.backends import H5NetCDFStore
from xarray.backends.common import ArrayWriter

try:
    from xarray.backends.writers import dump_to_store
except ImportError:  # xarray before 2025
    from xarray.backends.api import dump_to_store

#: Variables of at least this many bytes have their chunks compressed by threads.
LARGE = 1 << 26


class _Deferred(ArrayWriter):
    """xarray's array writer, except that it keeps the large arrays for :func:`_write_chunks`."""

    __slots__ = ("large",)

    def __init__(self):
        super().__init__()
        self.large = []

    def add(self, source, target, region=None):
        if region is None and isinstance(source, np.ndarray) and source.nbytes >= LARGE:
            self.large.append((source, target))
        else:
            super().add(source, target, region)


def netcdf_bytes(ds, encoding: dict) -> io.BytesIO:
    """``ds.to_netcdf(engine="h5netcdf", encoding=encoding)`` into memory, the large
    variables' chunks compressed by threads (a dataset with none: that call itself)."""
    buf = io.BytesIO()
    if not any(v.nbytes >= LARGE for v in ds.variables.values()):
        ds.to_netcdf(buf, engine="h5netcdf", encoding=encoding)
        return buf
    store = H5NetCDFStore.open(buf, mode="w")
    try:
        writer = _Deferred()
        dump_to_store(ds, store, writer, encoding=encoding)
        for source, target in writer.large:
            _write_chunks(target.get_array()._h5ds, source)
    finally:
        store.close()
    return buf


def _write_chunks(dset, data: np.ndarray) -> None:
    """Write ``data`` to the HDF5 dataset ``dset`` chunk by chunk, each shuffled and deflated
    as its filters say, by threads; through HDF5 itself where the chunks or filters are not
    ones of leading axes of 1 and whole trailing axes, shuffle and gzip."""
    chunks, shape = dset.chunks or (), data.shape
    m = next((i for i in range(len(shape) + 1) if chunks[i:] == shape[i:]), len(shape))
    plain = (not chunks or dset.compression != "gzip" or dset.fletcher32
             or dset.scaleoffset is not None or any(c != 1 for c in chunks[:m]))
    if plain:
        dset[...] = data
        return
    level, size = dset.compression_opts, data.dtype.itemsize

    def packed(index):
        block = np.ascontiguousarray(data[index])
        if dset.shuffle and size > 1:  # HDF5's shuffle: byte k of every element, k = 0, 1, …
            block = block.view(np.uint8).reshape(-1, size).T
        return zlib.compress(np.ascontiguousarray(block).tobytes(), level)

    indices = list(np.ndindex(*shape[:m]))
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        for index, chunk in zip(indices, pool.map(packed, indices)):
            dset.id.write_direct_chunk(index + (0,) * (len(shape) - m), chunk)
