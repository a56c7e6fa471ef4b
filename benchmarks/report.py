"""Ratios to the NumPy baseline, the printed table and the JSON file."""

from __future__ import annotations

import json
from pathlib import Path

COLUMNS = (
    # header, width, row → text
    ("kernel", 11, lambda r: r["kernel"]),
    ("R", 4, lambda r: f"{r['cells_per_kpc']}"),
    ("V0", 9, lambda r: f"{r['V0']:,}" if "V0" in r else ""),
    ("pts", 3, lambda r: f"{r['points']}"),
    ("runs", 4, lambda r: f"{r['runs']}"),
    ("dev", 3, lambda r: f"{r.get('devices', 1)}"),
    ("t0", 5, lambda r: f"{r['t0']}"),
    ("ms/step", 9, lambda r: f"{1e3 * r['step_s']:.2f}"),
    ("Mupd/s", 8, lambda r: f"{r['updates_per_s'] / 1e6:.1f}"),
    ("xNumPy", 7, lambda r: "" if r.get("x_numpy") is None else f"{r['x_numpy']:.2f}"),
    ("+-%", 4, lambda r: f"{100 * r['spread']:.0f}"),
    ("compile s", 9, lambda r: "" if r["compile_s"] is None else f"{r['compile_s']:.1f}"),
    ("peak MiB", 8, lambda r: f"{r['peak_rss_mib']:.0f}"),
    ("+MiB", 6, lambda r: f"{r['peak_rss_mib'] - r['base_rss_mib']:.0f}"),
)


def add_ratios(rows: list[dict]) -> None:
    """Set ``x_numpy``: each row's updates per second over the NumPy baseline's at the same
    R in the same benchmark run (``None`` where that baseline is missing)."""
    base = {r["cells_per_kpc"]: r["updates_per_s"] for r in rows
            if r["kernel"] == "numpy" and "updates_per_s" in r}
    for r in rows:
        ref = base.get(r["cells_per_kpc"])
        r["x_numpy"] = r["updates_per_s"] / ref if ref and "updates_per_s" in r else None


def header(machine: dict) -> str:
    m = machine
    return "\n".join([
        f"devices: {', '.join(m['devices'])}  (backend {m['backend']})",
        f"jax {m['jax']}, jaxlib {m['jaxlib']}, numpy {m['numpy']}, python {m['python']}",
        f"PRNG: {m['prng_impl']};  CPUs: {m['cpu_count']} ({m['cpu_affinity']} usable);  "
        f"load average (1 min) before/after: {m['load_before'][0]:.2f} / {m['load_after'][0]:.2f}",
    ])


def table(rows: list[dict]) -> str:
    lines = ["  ".join(h.rjust(w) for h, w, _ in COLUMNS)]
    for r in rows:
        if "step_s" in r:
            lines.append("  ".join(f(r).rjust(w) for _, w, f in COLUMNS))
        else:
            lead = "  ".join(f(r).rjust(w) for _, w, f in COLUMNS[:7])
            lines.append(f"{lead}  {r.get('skipped') or r.get('error')}")
    return "\n".join(lines)


def write_json(path: str | Path, machine: dict, settings: dict, rows: list[dict]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"machine": machine, "settings": settings, "results": rows}, indent=1))
