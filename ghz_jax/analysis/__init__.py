"""Analysis of simulated histories (docs/model.md §6–8).

Clusters of TCs (on the plane, or 3-D on a slab) and their statistics (mass-index fits and tail
tests via the ``powerlaw`` package, :func:`compare_tails`; their catalogue over every snapshot,
:func:`cluster_catalogue`), the Fermi-paradox constraints evaluated on states, and the analysis
behind the paper's figures and claims (its numbers, ensemble readers, :func:`analyse`), and the
observers of docs/model.md §7.1 (:func:`observers`, their silence and Hart's constraint)."""

from . import _constraints as constraints
from ._catalogue import CATALOGUE_FORMAT, cluster_catalogue, hull_area_kpc2, point_catalogue, write_catalogue
from ._clusters import (
    TAIL_ALTERNATIVES,
    Cluster,
    PowerLawFit,
    TailComparison,
    alpha_over_epochs,
    analyse_clusters,
    choose_s_min_ks,
    cluster_table,
    compare_tails,
    fit_alpha_lsq,
    fit_alpha_mle,
    hull_footprint,
    label_clusters,
    mass_function,
    resolve_connectivity,
)
from ._fermi_tests import FermiTests
from ._constraints import (
    R_SUN_KPC,
    global_hard,
    global_soft,
    likelihood,
    local_silence_hard,
    local_silence_soft,
    log_likelihood,
    nearby_sum,
    solar_ring,
)
from ._fermi import (
    candidate_silence,
    candidates,
    hart_never_held,
    local_silence_at_sun,
    nearby_max,
    observer_silence,
    observers,
    silent_candidates,
    sun_cell,
    tc_within,
)
from ._polar_clusters import (
    POLAR_CONNECTIVITY,
    analyse_polar_clusters,
    label_polar_clusters,
    polar_masses,
    snapshot_clusters,
    snapshot_connectivity,
)
from ._readers import disk_age_of, disk_offset_gyr, geometry_of, last_gyr_mask, step_myr_of, step_of
from ._paper import (
    LITERAL_SPAN_TOL_KPC,
    MLE_ALPHA_MAX,
    PAPER,
    Analysis,
    alpha_last_gyr,
    analyse,
    configured_tau_myr,
    default_pairing,
    fiducial_tau_myr,
    lengthscale_edges_kpc,
    lengthscale_mode_kpc,
    log_bin_stat,
    merge_sweeps,
    spanning_by_point,
    sweep_taus_myr,
    tau_of,
    trend,
)
