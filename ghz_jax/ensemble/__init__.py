"""Ensembles of histories (docs/model.md §6, §11, §12).

The run specification, the step-loop / ``vmap`` / ``shard_map`` driver over runs and
tensor points, the memory estimate and checkpoints."""

from ._checkpoint import hdf5_image, resume_notice, write_atomically
from ._compile_cache import CACHE_ENV, STORE_ENV, StoredProgram, default_cache_dir, use_compilation_cache
from ._devices import resolve_batching, run_mesh
from ._driver import census_width, chunk_bounds, lattice_counts, make_ensemble_fns, recorded_counts, simulate
from ._ensemble import Ensemble, versions
from ._memory import available_memory, check_memory, memory_estimate
from ._programs import DEFAULT_PROGRAMS, ProgramCache, Programs
from ._spec import BATCHING, DEFAULT_EPOCHS, RunSpec, as_batch, n_points, process_share, run_keys
