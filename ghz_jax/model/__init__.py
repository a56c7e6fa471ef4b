"""The model (docs/model.md §1–5): units and the time axis, the transition tensor, the Galaxy
(geometry, habitability, planet formation), reset events, and the rule of one step written
once, for every sampler in :mod:`ghz_jax.kernels`. Imports nothing else of ``ghz_jax``."""

from ._galaxy import (
    INERT,
    ONSET_MODES,
    RADIAL_MODES,
    Galaxy,
    Geometry,
    Habitability,
    InputCurve,
    default_amr,
    default_sfr,
    load_curve,
    p_habitable_earth,
)
from ._resets import Resets, disc_offsets, make_hit_fn, make_hit_indices
from ._rule import (
    Layout,
    categorical_from_rows,
    census,
    entry_hazards,
    layout,
    perceive,
    perceive_onehot,
    reset_rows,
    sample_exact,
    slot_hazards,
    slot_multipliers,
    table_hazards,
    tc_age,
)
from ._tensor import (
    CONVERSIONS,
    N_KINDS,
    N_STATES,
    PAPER_TABLE2_YR,
    RESET_KIND,
    RESET_PRESETS,
    SPREAD_MODES,
    TransitionTensor,
    draw_tau,
    element_name,
    fiducial,
    hazard_from_tau,
    parse_element,
    probability_from_tau,
    stack,
    tau_from_probability,
)
from ._time import DT_MYR, T_OFFSET_GYR, UNITS, disk_age_gyr
