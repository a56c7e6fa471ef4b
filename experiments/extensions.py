#!/usr/bin/env python
"""The paper's claims with each extension of docs/model.md §15–§16 on and off.

Each variant runs the main stage of ``experiments/reproduce_paper.py`` (the fiducial Table 2
tensor on the paper's Galaxy: 10 Gyr, resets, planet-formation onsets; snapshots over the last
2 Gyr) with its overrides, at the resolution and run count given by ``--set``, and evaluates
every claim of the reproduction table: the census and the epoch at which TCs become significant,
V/V0 and its rise, the cluster statistics (α, filling, lengthscales, spanning). The variants:

- ``off``: no extension (the reproduction's main ensemble at this resolution);
- ``panspermia``: ``tensor.panspermia = true``, P_012/P_013/P_014 at 1 Gyr, weighted by the
  stellar density (1 at the Sun, 2.16 at 6 kpc, 0.46 at 10 kpc);
- ``panspermia-flat``: the same elements with weight 1 everywhere, to separate the weighting
  from the channel;
- ``p034``: colonization of lifeless systems, P_034 = P_134 = P_234 (110 ± 10 Myr), on the
  GHZ alone: the baseline of the disk, where only P_034 can reach a lifeless outer system;
- ``disk``: the same on the colonizable disk of 2–15 kpc (``grid.beyond_ghz``), no life
  arising by itself outside the GHZ (``weights.outside_ghz = 0``);
- ``disk-fertile``: the same disk with biogenesis outside the GHZ as inside
  (``weights.outside_ghz = 1``);
- ``slab``: the 3-D disk of docs/model.md §17, 45 layers (±0.9 kpc, three scale heights, at
  R = 25) with the exponential vertical profile: habitability and resets weighted by
  ``exp(−|z|/0.3 kpc)``, the 26-cell neighbourhood, GRB balls.
- ``dt-0.5``, ``dt-0.25``: finer time steps (docs/model.md §18), ``time.dt_myr`` = 0.5 and
  0.25 Myr, everything else as ``off``;
- ``fast``, ``fast-dt-0.5``, ``fast-dt-0.25``: the fast-colonization point where clusters are
  large, P_134 = P_234 = 20 ± 10 Myr (the reproduction's shortest sweep value), at the three
  steps.

The default runs the variants up to ``slab``; the time-step variants are asked for by name
(experiments/rotation.md, "The time step")::

    python experiments/extensions.py --out results/time_steps_R25 --set grid.cells_per_kpc=25 \
        --set run.runs=4 --variants off,dt-0.5,dt-0.25,fast,fast-dt-0.5,fast-dt-0.25 \
        --figures-dir '' --update-md experiments/rotation.md

Besides the claims it writes the disk table: V/V0 over the GHZ, the TCs outside it per outer
cell and V over the whole disk, per variant; and for a slab the shares of live cells and TCs
by height.

It writes one table, claim × variant, to ``OUT/extensions_table.md`` and, with ``--update-md``,
into experiments/extensions.md between its markers. Each variant's files go to
``OUT/<variant>/`` and are reused by later calls (``--rerun`` forces a rerun); every stage
checkpoints after each chunk, so an interrupted call resumes::

    python experiments/extensions.py --out results/extensions_R25 \\
        --set grid.cells_per_kpc=25 --set run.runs=4 --update-md experiments/extensions.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run from a checkout without installing the package
    sys.path.insert(0, str(ROOT))

import reproduce_paper as rp  # noqa: E402
import waiting_readings as wr  # noqa: E402

from ghz_jax.model import PANSPERMIA  # noqa: E402

BEGIN, END = "<!-- BEGIN EXTENSIONS TABLE", "<!-- END EXTENSIONS TABLE -->"
SCRIPT = "experiments/extensions.py"
P034 = "tensor.timescales.P_034=[1.1e8, 1.0e7]"  # the paper's suggestion P_034 = P_134 = P_234
FAST_COL = ("tensor.timescales.P_134=[2.0e7, 1.0e7]", "tensor.timescales.P_234=[2.0e7, 1.0e7]")
POLAR = ('grid.lattice="polar"',)  # docs/model.md §19: a flat 220 km/s rotation curve by default
VARIANTS = {
    "off": [],
    "panspermia": ["tensor.panspermia=true"],
    "panspermia-flat": ["tensor.panspermia=true", *(f"weights.elements.{e}=1.0" for e in PANSPERMIA)],
    "p034": [P034],
    "disk": [P034, "grid.beyond_ghz=true"],
    "disk-fertile": [P034, "grid.beyond_ghz=true", "weights.outside_ghz=1.0"],
    "slab": ["grid.layers=45"],
    "dt-0.5": ["time.dt_myr=0.5"],
    "dt-0.25": ["time.dt_myr=0.25"],
    "fast": [*FAST_COL],
    "fast-dt-0.5": [*FAST_COL, "time.dt_myr=0.5"],
    "fast-dt-0.25": [*FAST_COL, "time.dt_myr=0.25"],
    "polar-fixed": [*POLAR, 'rotation.curve="none"'],
    "polar": [*POLAR],
    "fast-polar-fixed": [*FAST_COL, *POLAR, 'rotation.curve="none"'],
    "fast-polar": [*FAST_COL, *POLAR],
}
#: What runs without ``--variants``: the extensions of docs/model.md §15–§17.
DEFAULT = ("off", "panspermia", "panspermia-flat", "p034", "disk", "disk-fertile", "slab")
#: Height bands of the slab table, kpc (|z| of the layer centres).
BANDS = ((0.0, 0.1), (0.1, 0.3), (0.3, 0.6), (0.6, 0.9))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", default=",".join(DEFAULT),
                   help="comma-separated variants (default: %(default)s)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="a configuration override of every run, e.g. grid.cells_per_kpc=25")
    p.add_argument("--out", default=str(ROOT / "results" / "extensions"), metavar="DIR")
    p.add_argument("--rerun", action="store_true", help="rerun variants whose numbers exist")
    p.add_argument("--update-md", metavar="PATH", help="splice the table into this markdown file")
    p.add_argument("--figures-dir", default=str(HERE / "figures" / "extensions"), metavar="DIR",
                   help="where the figures go ('' for none; default %(default)s)")
    return p


def radial_table(out: Path, names: list[str], rings=((6, 7), (7, 8), (8, 9), (9, 10))) -> str:
    """Markdown: the lifeless (σ = 0) and TC (σ = 3) shares at t_now in rings of 1 kpc, per
    variant (all runs pooled): where the stellar-density weight acts."""
    import numpy as np

    from ghz_jax import load_results
    from ghz_jax.analysis import geometry_of

    head = " | ".join(f"{lo}–{hi} kpc" for lo, hi in rings)
    lines = [f"| variant | share | {head} |", "|---|---|" + "---|" * len(rings)]
    for name in names:
        ens = load_results(out / name / "main.h5")
        geo = geometry_of(ens)
        t_now = max(ens.snapshots)
        lattice = ens.snapshots[t_now]["lattice"][0]  # (runs, n, n)
        masks = [geo.active & (geo.radius_kpc >= lo) & (geo.radius_kpc < hi) for lo, hi in rings]
        for state, label in ((0, "σ = 0 (lifeless)"), (3, "σ = 3 (TC)")):
            cells = " | ".join(f"{(lattice[:, m] == state).mean():.4f}" for m in masks)
            lines.append(f"| {name} | {label} at t = {t_now} | {cells} |")
    return "\n".join(lines)


def _mean_se(x) -> str:
    import numpy as np

    x = np.asarray(x, float)
    return f"{x.mean():.4f} ± {x.std(ddof=1) / np.sqrt(x.size):.4f}" if x.size > 1 else f"{x.mean():.4f}"


def disk_table(out: Path, names: list[str]) -> str:
    """Markdown: per variant, at t_now (mean ± s.e. over runs), V/V0 over the GHZ, the TCs
    outside the GHZ per outer cell, V/V_disk over the whole colonizable disk, and all TCs over
    the GHZ's V0 (what V/V0 would read if it counted the colonies outside); docs/model.md §16."""
    from ghz_jax import load_results

    lines = ["| variant | V/V0 (GHZ) | TCs outside / V_outer | V/V_disk | all TCs / V0 | cells V0, V_outer |",
             "|---|---|---|---|---|---|"]
    for name in names:
        ens = load_results(out / name / "main.h5")
        ghz = ens.census[0, :, -1, 3]
        if ens.census_outer is None:
            lines.append(f"| {name} | {_mean_se(ghz / ens.V0)} | — | — | — | {ens.V0:,}, — |")
            continue
        outer = ens.census_outer[0, :, -1, 3]
        lines.append(f"| {name} | {_mean_se(ghz / ens.V0)} | {_mean_se(outer / ens.V_outer)} | "
                     f"{_mean_se(ens.v_over_v_disk[0, :, -1])} | {_mean_se((ghz + outer) / ens.V0)} | "
                     f"{ens.V0:,}, {ens.V_outer:,} |")
    return "\n".join(lines)


def slab_table(out: Path, names: list[str]) -> str:
    """Markdown: per slab variant, at t_now (all runs pooled), the share of cells alive
    (σ ≥ 1) and holding a TC (σ = 3) in each band of height :data:`BANDS`, and the TCs of the
    mid-plane's two layers per cell against the whole slab's V/V0 (docs/model.md §17)."""
    import numpy as np

    from ghz_jax import load_results
    from ghz_jax.analysis import geometry_of

    head = " | ".join(f"alive, TC at {a:g}–{b:g} kpc" for a, b in BANDS)
    lines = [f"| variant | V/V0 (whole slab) | mid-plane V/V0 | {head} | layers, V0 |",
             "|---|---|---|" + "---|" * len(BANDS) + "---|"]
    for name in names:
        ens = load_results(out / name / "main.h5")
        geo = geometry_of(ens)
        if not geo.layers:
            continue
        lat = ens.snapshots[max(ens.snapshots)]["lattice"][0]  # (runs, N_z, n, n)
        act, z = geo.plane_active, np.abs(geo.height_kpc)
        mid = np.argsort(z)[:2]
        cells = []
        for a, b in BANDS:
            sel = lat[:, (z >= a) & (z < b)][..., act]
            cells.append(f"{(sel >= 1).mean():.3f}, {(sel == 3).mean():.4f}" if sel.size else "—")
        mid_v = (lat[:, mid][..., act] == 3).mean()
        lines.append(f"| {name} | {_mean_se(ens.v_over_v0[0, :, -1])} | {mid_v:.4f} | "
                     f"{' | '.join(cells)} | {geo.layers}, {ens.V0:,} |")
    return "\n".join(lines)


def _slab_figure(ens: dict, fig_dir: Path) -> Path | None:
    """The slab variants' shares of live cells and TCs against height at t_now, and a vertical
    cut (x–z, through the box's centre row) of run 0 at t_now."""
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import ListedColormap

    from ghz_jax.analysis import geometry_of

    slabs = [n for n, e in ens.items() if geometry_of(e).layers]
    if not slabs:
        return None
    cmap = ListedColormap(["#f2efe6", "#9ccf8a", "#3f8f5a", "#d62728", "white"])
    fig, axes = plt.subplots(1 + len(slabs), 1, figsize=(11, 3.2 * (1 + len(slabs))), squeeze=False)
    prof = axes[0, 0]
    for i, name in enumerate(slabs):
        e, geo = ens[name], geometry_of(ens[name])
        t = max(e.snapshots)
        lat = e.snapshots[t]["lattice"][0][..., geo.plane_active]  # (runs, N_z, V0 per layer)
        prof.plot(geo.height_kpc, (lat >= 1).mean((0, 2)), f"C{i}-", label=f"{name}: alive (σ ≥ 1)")
        prof.plot(geo.height_kpc, (lat == 3).mean((0, 2)), f"C{i}--", label=f"{name}: TC (σ = 3)")
        cut = e.snapshots[t]["lattice"][0, 0][:, geo.n // 2, :]  # (N_z, n): z against x
        h = geo.n_layers / 2 * geo.cell_kpc
        ax = axes[1 + i, 0]
        ax.imshow(cut, cmap=cmap, vmin=-0.5, vmax=4.5, origin="lower", aspect="auto",
                  extent=(*geo.extent_kpc()[:2], -h, h), interpolation="nearest")
        ax.set(xlabel="x [kpc]", ylabel="z [kpc]",
               title=f"{name}, run 0, t = {t}: the cut y ≈ 0 (σ = 0/1/2/3 light/green/dark green/red)")
        ax.title.set_fontsize("small")
    prof.set(xlabel="height z [kpc]", ylabel="share at t_now (GHZ cells)", yscale="log", ylim=(1e-4, 1.05),
             title="Live cells and TCs against height, all runs pooled")
    prof.legend(fontsize="small")
    return _save(fig, fig_dir / "extensions_slab.png")


def figures(out: Path, names: list[str], fig_dir: Path) -> list[Path]:
    """The extensions' figures in ``fig_dir``: the mean V/V0 (and V/V_disk) against the
    thin-disk age, the lifeless and TC shares against radius at t_now, and the lattice of run 0
    at t_now of every disk variant (docs/model.md §15–§16)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import ListedColormap

    from ghz_jax import load_results
    from ghz_jax.analysis import disk_age_of, geometry_of

    fig_dir.mkdir(parents=True, exist_ok=True)
    ens = {name: load_results(out / name / "main.h5") for name in names}
    paths = []
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    for i, (name, e) in enumerate(ens.items()):
        age, color = disk_age_of(e, e.t), f"C{i}"
        ax.plot(age, e.v_over_v0[0].mean(0), color=color, label=f"{name}: V/V0 (GHZ)")
        if e.census_outer is not None:
            ax.plot(age, e.v_over_v_disk[0].mean(0), color=color, ls="--", label=f"{name}: V/V_disk")
    ax.set(yscale="log", ylim=(1e-5, 1), xlabel="thin-disk age [Gyr]", ylabel="TC fraction (mean of runs)",
           title="TCs per system: the GHZ (V/V0) and the whole colonizable disk (V/V_disk)")
    ax.legend(fontsize="small", ncol=2)
    paths.append(_save(fig, fig_dir / "extensions_v.png"))

    edges = np.arange(0.0, 15.01, 0.25)
    fig, (a0, a3) = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    for i, (name, e) in enumerate(ens.items()):
        geo = geometry_of(e)
        lattice = e.snapshots[max(e.snapshots)]["lattice"][0]  # (runs, n, n)
        ring = np.digitize(geo.radius_kpc, edges) - 1
        mid, share0, share3 = [], [], []
        for k in range(len(edges) - 1):
            m = geo.active & (ring == k)
            if m.any():
                mid.append(edges[k] + 0.125)
                share0.append((lattice[:, m] == 0).mean())
                share3.append((lattice[:, m] == 3).mean())
        a0.plot(mid, share0, f"C{i}.-", label=name)
        a3.plot(mid, share3, f"C{i}.-", label=name)
    for a, what in ((a0, "lifeless (σ = 0)"), (a3, "TC (σ = 3)")):
        a.axvspan(6, 10, color="0.9", zorder=0)
        a.set(xlabel="galactocentric radius [kpc]", ylabel=f"share {what} at t_now", ylim=(0, 1.02))
    a3.set_yscale("log")
    a3.set_ylim(1e-4, 1.02)
    a0.legend(fontsize="small")
    fig.suptitle("Radial profiles at t_now, all runs pooled (GHZ shaded)")
    paths.append(_save(fig, fig_dir / "extensions_radial.png"))

    disks = [n for n, e in ens.items() if e.census_outer is not None]
    if disks:
        cmap = ListedColormap(["#f2efe6", "#9ccf8a", "#3f8f5a", "#d62728", "white"])
        fig, axes = plt.subplots(1, len(disks), figsize=(5.6 * len(disks), 5.6), squeeze=False)
        for ax, name in zip(axes[0], disks):
            e, geo = ens[name], geometry_of(ens[name])
            t = max(e.snapshots)
            ax.imshow(e.snapshots[t]["lattice"][0, 0], cmap=cmap, vmin=-0.5, vmax=4.5, origin="lower",
                      extent=geo.extent_kpc(), interpolation="nearest")
            for r, ls in ((geo.disk_inner_kpc, ":"), (geo.r_inner_kpc, "--"), (geo.r_outer_kpc, "--"),
                          (geo.disk_outer_kpc, ":")):
                ax.add_patch(plt.Circle((0, 0), r, fill=False, ls=ls, lw=0.8, color="k"))
            ax.set(title=f"{name}, run 0, t = {t}: σ = 0/1/2/3 light/green/dark green/red",
                   xlabel="x [kpc]", ylabel="y [kpc]")
            ax.title.set_fontsize("small")
        paths.append(_save(fig, fig_dir / "extensions_disk_map.png"))
    slab = _slab_figure(ens, fig_dir)
    return paths + ([slab] if slab else [])


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Run (or reuse) every variant, then write the table; returns the exit status."""
    args = _parser().parse_args(argv)
    names = wr.parse_names(args.variants, VARIANTS, "--variants")
    args.stages, args.sweep_set = "main", []  # what waiting_readings.run_variant reads
    out = Path(args.out)
    results = {v: wr.run_variant(v, VARIANTS[v], args, out / v) for v in names}
    table = (wr.readings_table(results, SCRIPT) + "\n\n" + radial_table(out, names) + "\n\n"
             + disk_table(out, names))
    if any("grid.layers=" in o for v in names for o in VARIANTS[v]):
        table += "\n\n" + slab_table(out, names)
    (out / "extensions_table.md").write_text(table + "\n")
    if args.figures_dir:
        for path in figures(out, names, Path(args.figures_dir)):
            rp.log(f"wrote {path}")
    rp.log(f"wrote {out / 'extensions_table.md'}")
    if args.update_md:
        wr.splice(Path(args.update_md), table, BEGIN, END, SCRIPT)
        rp.log(f"updated the extensions table in {args.update_md}")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
