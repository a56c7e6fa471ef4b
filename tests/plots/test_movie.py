"""The movie of the Galaxy (ghz_jax.plots.write_movie, `ghz-jax movie`) on a tiny results file:
one GIF frame per snapshot epoch, and one-line errors (exit status 2) for bad input."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from ghz_jax import cli
from ghz_jax import io as gio
from ghz_jax import plots
from ghz_jax.ensemble import Ensemble
from ghz_jax.model import INERT

EPOCHS = [0, 100, 200, 300, 400]
T_NOW, POINTS, RUNS = 400, 1, 2


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A synthetic ensemble on the 20 x 20 box of 1 cell/kpc, saved as a results file."""
    resolved = gio.resolve(gio.apply_overrides({}, [
        "grid.cells_per_kpc=1", f"time.t_now={T_NOW}", f"run.runs={RUNS}", f"run.snapshot_epochs={EPOCHS}",
    ]))
    geo = resolved.galaxy.geometry
    rng = np.random.default_rng(2)
    snaps = {}
    for ep in EPOCHS:
        lat = np.where(geo.active, rng.integers(0, 4, (POINTS, RUNS, geo.n, geo.n)), INERT).astype(np.uint8)
        snaps[ep] = {"lattice": lat, "tc_age": np.where(lat == 3, 1, -1).astype(np.int16)}
    census = rng.multinomial(geo.V0, [0.4, 0.3, 0.2, 0.1], size=(POINTS, RUNS, T_NOW + 1)).astype(np.int32)
    ens = Ensemble(census, snaps, geo.V0, resolved.config, {"seed": 0})
    return gio.save_results(ens, tmp_path_factory.mktemp("movie") / "r.h5")


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("ghz-jax: error: ") and err.count("\n") == 1, err
    return err


def test_movie_command_writes_one_gif_frame_per_epoch(results, tmp_path, capsys):
    out = tmp_path / "galaxy.gif"
    assert cli.main(["movie", str(results), "--out", str(out), "--run", "1", "--fps", "5", "--dpi", "40"]) == 0
    assert str(out) in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == len(EPOCHS)
        assert im.info["duration"] == 200  # 1000 / fps ms
    assert not list(tmp_path.glob("*.tmp*"))


def test_write_movie_api(results, tmp_path):
    ens = gio.load_results(results)
    assert plots.movie_epochs(ens) == EPOCHS
    path = plots.write_movie(ens, tmp_path / "m.gif", dpi=30)
    with Image.open(path) as im:
        assert im.n_frames == len(EPOCHS)


def test_movie_command_bad_input_exits_2_with_one_line(results, tmp_path, capsys):
    foreign = tmp_path / "foreign.h5"
    foreign.write_bytes(b"\x89HDF not really")
    out = tmp_path / "g.gif"
    for path in (tmp_path / "missing.h5", foreign):
        assert cli.main(["movie", str(path), "--out", str(out)]) == cli.EXIT_ERROR
        _one_error_line(capsys)
    assert cli.main(["movie", str(results), "--out", str(out), "--run", str(RUNS)]) == cli.EXIT_ERROR
    assert "out of range" in _one_error_line(capsys)
    assert cli.main(["movie", str(results), "--out", str(tmp_path / "g.avi")]) == cli.EXIT_ERROR
    assert ".gif" in _one_error_line(capsys)
    assert not out.exists()


def test_mp4_without_ffmpeg_says_to_use_gif(results, tmp_path, capsys, monkeypatch):
    from ghz_jax.plots import _movie

    monkeypatch.setattr(_movie, "_ffmpeg_path", lambda: None)
    out = tmp_path / "g.mp4"
    assert cli.main(["movie", str(results), "--out", str(out)]) == cli.EXIT_ERROR
    err = _one_error_line(capsys)
    assert "ffmpeg" in err and ".gif" in err
    assert not out.exists()


def test_movie_without_snapshots_says_how_to_record_them(results, tmp_path, capsys):
    ens = gio.load_results(results)
    bare = gio.save_results(Ensemble(ens.census, {}, ens.V0, ens.config, {"seed": 0}), tmp_path / "bare.h5")
    assert cli.main(["movie", str(bare), "--out", str(tmp_path / "g.gif")]) == cli.EXIT_ERROR
    assert "run.snapshot_epochs" in _one_error_line(capsys)
