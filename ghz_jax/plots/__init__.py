"""Figures (matplotlib): the census and V/V0 of a results file, the paper's figures, a movie;
on a 3-D slab the maps show one layer or a projection (:func:`snapshot_map`).

The analysis the paper's figures draw lives in :mod:`ghz_jax.analysis`; its names used here
(:func:`~ghz_jax.analysis.analyse`, :data:`~ghz_jax.analysis.PAPER`,
:func:`~ghz_jax.analysis.merge_sweeps`, ...) are re-exported for the callers of this module."""

from ..analysis import (
    PAPER,
    Analysis,
    alpha_last_gyr,
    analyse,
    default_pairing,
    geometry_of,
    merge_sweeps,
    spanning_by_point,
    sweep_taus_myr,
    tau_of,
    trend,
)
from ._census import BAND_LABEL, STATE_COLORS, STATE_LABELS, ordered_colors, plot_census, plot_v_over_v0
from ._census import write_figures as write_census_figures
from ._maps import PROJECTION, snapshot_map
from ._movie import MOVIE_SUFFIXES, SNAPSHOT_HINT, movie_epochs, write_movie
from ._paper import (
    CATALOGUE_FILE,
    FIGURES,
    NO_CLUSTERS,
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
    setting_text,
)
from ._paper import write_figures as write_paper_figures
from ._atlas import MAPS, atlas_figure, plot_atlas_lines, plot_atlas_map, write_atlas_figures
