"""Analysis of simulated histories (docs/model.md §6, §8): clusters of TCs and their
statistics, and the Fermi-paradox constraints evaluated on states."""

from . import _constraints as constraints
from ._clusters import (
    Cluster,
    PowerLawFit,
    alpha_over_epochs,
    analyse_clusters,
    choose_s_min_ks,
    cluster_table,
    fit_alpha_lsq,
    fit_alpha_mle,
    label_clusters,
    mass_function,
)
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
