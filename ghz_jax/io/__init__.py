"""Input and output (docs/model.md §6, §12): the documented TOML configuration schema and its
resolution into model objects, and the self-describing results file (a labelled dataset that
opens in xarray)."""

from ._config import (
    DEFAULT_PRESET,
    PARAMETER_KEYS,
    PRESETS,
    SCHEMA,
    ConfigError,
    Resolved,
    apply_overrides,
    default_config,
    load_toml,
    merge,
    point_labels,
    preset_config,
    resolve,
    to_toml,
    toml_key,
)
from ._results import ATLAS_FORMAT, FORMAT, open_results, write_dataset
from ._results import load as load_results
from ._results import merge as merge_results
from ._results import save as save_results
