"""Regenerate the default input tables shipped in ``ghz_jax/data`` (docs/model.md §4).

Both curves are the analytic forms fixed in docs/model.md §4, tabulated every 0.01 Gyr of lookback
age. The SFR is a *schematic shape* of the Rocha-Pinto et al. (2000) history, not digitized
data; the header of the CSV says so.

    python experiments/make_input_tables.py
"""

from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "ghz_jax" / "data"
AGES = np.round(np.arange(0.0, 13.1 + 1e-9, 0.01), 2)


def gauss(a, mu, w):
    return np.exp(-((a - mu) ** 2) / (2 * w**2))


def sfr(a):
    return (1 - 0.04 * a) * (1 + gauss(a, 0.5, 0.35) + gauss(a, 3.5, 0.8) + 0.8 * gauss(a, 8.0, 0.6))


def feh(a):
    return -0.70 + 0.56 * (15 - a) / 15


def write(name, header, column, values):
    lines = [f"# {h}" for h in header] + [f"age_gyr,{column}"]
    lines += [f"{a:.2f},{v:.6g}" for a, v in zip(AGES, values)]
    (DATA / name).write_text("\n".join(lines) + "\n")


write(
    "sfr_schematic.csv",
    [
        "Star formation rate of the Galactic thin disk vs lookback age (arbitrary units).",
        "PROVENANCE: a SCHEMATIC SHAPE of the Rocha-Pinto et al. (2000) history (bursts 0-1,",
        "2-5 and 7-9 Gyr ago, amplitude 2-3x, slow secular rise), NOT digitized data.",
        "Formula (docs/model.md §4): SFR(a) = (1 - 0.04 a) [1 + G(a;0.5,0.35) + G(a;3.5,0.8) + 0.8 G(a;8.0,0.6)],",
        "G(a;mu,w) = exp(-(a-mu)^2/(2 w^2)), a in Gyr. Made by experiments/make_input_tables.py.",
    ],
    "sfr",
    sfr(AGES),
)
write(
    "amr_default.csv",
    [
        "Age-metallicity relation of the thin disk: [Fe/H] vs lookback age.",
        "PROVENANCE: the linear form fixed in docs/model.md §4, [Fe/H](a) = -0.70 + 0.56 (15 - a)/15,",
        "a in Gyr (Lineweaver 2001 structure); not fitted to data here.",
        "Made by experiments/make_input_tables.py.",
    ],
    "feh",
    feh(AGES),
)
