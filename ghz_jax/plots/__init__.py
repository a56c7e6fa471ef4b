"""Figures (matplotlib): the census and V/V0 of a results file, and the paper's figures."""

from ._census import STATE_COLORS, STATE_LABELS, plot_census, plot_v_over_v0
from ._census import write_figures as write_census_figures
from ._paper import (
    FIGURES,
    PAPER,
    Analysis,
    alpha_last_gyr,
    analyse,
    default_pairing,
    fig03_census,
    fig04_map,
    fig05_polygon,
    fig06_filling,
    fig07_mass_function,
    fig08_lengthscale,
    fig09_alpha_late_epochs,
    fig10_alpha_last_gyr,
    fig11_v_over_v0_sweep,
    fig12_p230_sensitivity,
    fig13_spanning_vs_tau,
    merge_sweeps,
    spanning_by_point,
    sweep_taus_myr,
    tau_of,
    trend,
)
from ._paper import write_figures as write_paper_figures
