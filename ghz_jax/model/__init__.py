"""The model (docs/model.md §1–5), the layer every other one builds on.

Units and the time axis, the transition tensor, the Galaxy (geometry, habitability, planet
formation), reset events, and the rule of one step written once, for every sampler in
:mod:`ghz_jax.kernels`. Imports nothing else of ``ghz_jax``."""

from ._errors import ParameterError, Problem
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
from ._geometries import LATTICES, make_geometry
from ._keys import (
    INIT_ENTRY,
    INIT_ONSET,
    INIT_RUN_SPREAD,
    INIT_SOJOURN,
    STEP_COUNTERFACTUAL,
    STEP_ENTRY,
    STEP_GUMBEL,
    STEP_HITS,
    STEP_SOJOURN,
    STEP_UNIFORM,
    init_key,
    run_keys,
    step_key,
    stream,
)
from ._polar import (
    KMS_IN_KPC_PER_MYR,
    NEIGHBOUR_RADIUS,
    ROTATION_CURVES,
    Footprint,
    PolarGeometry,
    PolarTables,
    RotationCurve,
    footprint,
    footprint_cells,
    polar_neighbours,
    polar_perceive,
    polar_tables,
)
from ._resets import Resets, disc_offsets, make_hit_fn, make_hit_indices
from ._rule import (
    Layout,
    below,
    categorical_from_rows,
    census,
    entry_hazards,
    initial_lattice,
    layout,
    make_perceive,
    perceive,
    perceive_onehot,
    pick_slot,
    region_census,
    reset_rows,
    sample_exact,
    setting_weights,
    slot_elements,
    slot_hazards,
    slot_multipliers,
    sojourn_hazards,
    table_hazards,
    tc_age,
    timer_hazards,
)
from ._tensor import (
    CONVERSIONS,
    GAMMA_SHAPE_MAX,
    N_KINDS,
    N_STATES,
    PANSPERMIA,
    PANSPERMIA_YR,
    PAPER_TABLE2_YR,
    RESET_KIND,
    RESET_PRESETS,
    SPREAD_MODES,
    WAITING_MODES,
    TensorStructure,
    TransitionTensor,
    below_step,
    draw_tau,
    element_name,
    fiducial,
    hazard_from_tau,
    panspermia_timescales,
    parse_element,
    point_labels,
    probability_from_tau,
    stack,
    sweep_timescales,
    step_text,
    tau_from_probability,
)
from ._time import DT_MYR, T_OFFSET_GYR, UNITS, disk_age_gyr
from ._waiting import (
    age_hazard,
    draw_duration,
    event_time,
    is_timer,
    survival,
)
from ._weights import STELLAR_DENSITY, SlotWeights, Weights
