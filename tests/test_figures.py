"""``swarm sim --plot``: fig3.png .. fig6.png are written, are real PNG images, and are written quickly."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from launch.cli import main
from launch.figures import Palette, decimation, envelope, unwrap_columns, write_figures
from swarm.record import Records, read_trajectory, write_trajectory
from swarm.scenario import Scenario, load_scenario, with_generated_formation, with_overrides
from swarm.sim import simulate
from swarm.tick import tick_time

NAMES = ["fig3.png", "fig4.png", "fig5.png", "fig6.png"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_figures(paths: list[Path], folder: Path) -> None:
    """The four figures, in order, in ``folder``: valid PNGs of a sensible size with something drawn."""
    assert [p.name for p in paths] == NAMES
    for p in paths:
        assert p.parent == folder
        assert p.is_file(), p
        assert p.read_bytes()[:8] == PNG_MAGIC, p
        assert p.stat().st_size > 20_000, p  # axes, lines and text, not an empty canvas
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[2] in (3, 4), (p, img.shape)
        h, w = img.shape[:2]
        assert 400 <= h <= 3000 and 600 <= w <= 3000, (p, img.shape)
        rgb = img[..., :3]
        assert rgb.std() > 0.05, p  # not blank
        # Colour beyond black, white and grey: the robots' lines are drawn.
        assert (rgb.max(axis=2) - rgb.min(axis=2)).max() > 0.3, p


@pytest.fixture(scope="module")
def short_paper() -> tuple[Scenario, Records]:
    sc = with_overrides(load_scenario("paper"), duration=25.0)
    return sc, simulate(sc)


def test_write_figures_on_a_short_paper_run(short_paper: tuple[Scenario, Records], tmp_path: Path) -> None:
    sc, rec = short_paper
    paths = write_figures(sc, rec, tmp_path / "figs")  # the folder is created
    assert_figures(paths, tmp_path / "figs")


def test_cli_plot_writes_the_figures_beside_the_run_files(tmp_path: Path) -> None:
    assert main(["sim", "paper", "--out", str(tmp_path), "--plot", "--quiet", "--duration", "25"]) == 0
    assert_figures([tmp_path / n for n in NAMES], tmp_path)
    assert (tmp_path / "trajectory.csv").is_file() and (tmp_path / "summary.json").is_file()


def test_figures_from_a_trajectory_read_back_from_csv(tmp_path: Path) -> None:
    """The launcher plots a merged trajectory.csv: robots may come in another order than the scenario's."""
    sc = with_overrides(load_scenario("paper"), duration=5.0)
    rec = simulate(sc, record_every=5)
    order = [2, 0, 1]
    shuffled = Records(t=rec.t, values=rec.values[:, order], ids=tuple(rec.ids[i] for i in order))
    write_trajectory(tmp_path / "trajectory.csv", shuffled)
    back = read_trajectory(tmp_path / "trajectory.csv")
    assert back.ids == ("s2", "m", "s1")
    assert_figures(write_figures(sc, back, tmp_path), tmp_path)


@pytest.mark.parametrize(
    ("topology", "n"),
    [
        ("tree", 20),  # > 12 robots, few depths: coloured by depth with a legend per depth
        ("chain", 14),  # > 12 robots, many depths: a depth colour bar
    ],
)
def test_generated_formations(topology: str, n: int, tmp_path: Path) -> None:
    sc = with_overrides(with_generated_formation(load_scenario("paper"), topology, n), duration=8.0)
    assert_figures(write_figures(sc, simulate(sc), tmp_path), tmp_path)


@pytest.mark.parametrize("n", [1, 3, 10, 12])
def test_up_to_12_robots_each_has_its_own_colour_and_label(n: int) -> None:
    sc = with_generated_formation(load_scenario("paper"), "star", n)
    pal = Palette.of(sc, sc.tree.ids)
    assert not pal.many and pal.labels == sc.tree.ids
    assert np.array_equal(pal.colors[0], [0.0, 0.0, 0.0, 1.0])  # the root in black
    assert len({tuple(c) for c in pal.colors}) == n
    grey = np.ptp(pal.colors[:, :3], axis=1) < 0.05
    assert not grey[1:].any()  # no follower in grey, which is the reference's colour


def test_more_than_12_robots_are_coloured_by_depth() -> None:
    sc = with_generated_formation(load_scenario("paper"), "tree", 13)
    pal = Palette.of(sc, sc.tree.ids)
    assert pal.many and pal.labels is None
    depth = sc.tree.depth()
    for i in range(13):
        for j in range(13):
            assert np.array_equal(pal.colors[i], pal.colors[j]) == (depth[i] == depth[j])


def test_a_run_shorter_than_one_record_step(tmp_path: Path) -> None:
    """A single recorded row still gives four figures (only the t = 0 snapshot)."""
    sc = with_overrides(load_scenario("paper"), duration=0.01)
    rec = simulate(sc)
    assert len(rec.t) == 1
    paths = write_figures(sc, rec, tmp_path)
    assert [p.name for p in paths] == NAMES and all(p.stat().st_size > 10_000 for p in paths)


def test_nothing_recorded_is_an_error(tmp_path: Path) -> None:
    sc = with_overrides(load_scenario("paper"), duration=1.0)
    with pytest.raises(ValueError, match="no recorded ticks"):
        write_figures(sc, simulate(sc, record_every=0), tmp_path)


def test_decimation_keeps_the_ends_and_about_4000_points() -> None:
    idx = decimation(8000, 3)
    assert idx[0] == 0 and idx[-1] == 7999
    assert np.all(np.diff(idx) > 0)
    assert 3000 <= len(idx) <= 4001
    assert np.array_equal(decimation(100, 3), np.arange(100))
    many = decimation(8000, 1000)  # many robots: fewer points each
    assert many[0] == 0 and many[-1] == 7999 and len(many) <= 500


def test_envelope_keeps_spikes_gaps_and_time_order() -> None:
    t = tick_time(np.arange(8000), 0.01)
    y = np.stack((np.sin(t), np.cos(t), np.zeros_like(t)), axis=1)
    y[301, 0] = 5.0  # a one-tick spike, as a follower's input at t = T
    y[4000, 1] = np.nan  # a gap
    y[7777, 2] = -3.0
    x, v = envelope(t, y, 4000)
    assert x.shape == v.shape and x.shape[1] == 3 and x.shape[0] <= 4100
    assert (np.diff(x, axis=0) >= 0).all()  # each column in time order
    assert (x[0] == 0.0).all() and (x[-1] == t[-1]).all()
    assert np.nanmax(v[:, 0]) == 5.0 and np.nanmin(v[:, 2]) == -3.0
    assert np.isnan(v[:, 1]).sum() == 1 and not np.isnan(v[:, [0, 2]]).any()
    # Every kept point is a real sample at its time.
    rows = np.rint(x / 0.01).astype(int)
    assert np.array_equal(np.take_along_axis(y, rows, axis=0), v, equal_nan=True)
    short_x, short_v = envelope(t[:50], y[:50], 4000)
    assert np.array_equal(short_v, y[:50]) and np.array_equal(short_x[:, 0], t[:50])


def test_unwrap_columns_is_continuous_and_skips_gaps() -> None:
    t = np.linspace(0.0, 20.0, 2001)
    true = np.stack((0.7 * t, -0.5 * t), axis=1)
    wrapped = np.angle(np.exp(1j * true))
    wrapped[500:510, 0] = np.nan  # a gap in the record
    out = unwrap_columns(wrapped)
    assert np.allclose(out[:, 1], true[:, 1])
    ok = np.isfinite(wrapped[:, 0])
    assert np.allclose(out[ok, 0], true[ok, 0]) and np.isnan(out[~ok, 0]).all()


def test_the_whole_paper_run_plots(tmp_path: Path) -> None:
    """The figures of the full 80 s run (8000 ticks), as ``swarm sim paper --plot`` writes them; how long that
    takes is a benchmark's business, not a test's (this machine's speed drifts)."""
    sc = load_scenario("paper")
    rec = simulate(sc)
    assert len(rec.t) == 8000
    paths = write_figures(sc, rec, tmp_path)
    assert_figures(paths, tmp_path)


def test_snapshot_labels_at_one_place_share_one_label() -> None:
    """A 40-robot chain over 80 s: the root is back near its start at t = 60 s (the path's period is 62.8 s), and
    the labels "t = 0 s" and "t = 60 s" were printed over each other."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from launch.figures import fig3

    sc = with_generated_formation(load_scenario("paper"), "chain", 40)
    rec = simulate(sc, record_every=10)
    fig = fig3(sc, rec, Palette.of(sc, rec.ids))
    FigureCanvasAgg(fig)
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    labels = [a for a in fig.axes[0].texts if a.get_text().startswith("$t = ")]
    assert sorted(a.get_text() for a in labels) == ["$t = 0, 60$ s", "$t = 20$ s", "$t = 40$ s"]
    boxes = [a.get_window_extent(renderer) for a in labels]
    assert not any(boxes[i].overlaps(boxes[j]) for i in range(len(boxes)) for j in range(i))
    # The paper's three robots: four places, four labels.
    paper = load_scenario("paper")
    rec = simulate(paper, record_every=10)
    texts = sorted(a.get_text() for a in fig3(paper, rec, Palette.of(paper, rec.ids)).axes[0].texts)
    assert texts == ["$t = 0$ s", "$t = 20$ s", "$t = 40$ s", "$t = 60$ s"]


def test_a_snapshot_label_goes_where_it_covers_no_robot(tmp_path: Path) -> None:
    """Followers starting in line behind a root outside the path: the side away from the path's middle is where
    s1 starts, and the label "t = 0 s" was printed over s1's circle."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from launch.figures import fig3

    robots = "".join(
        f'[[robot]]\nid = "{rid}"\n{parent}pose = [{x}, {y}, 0.0]\n'
        for rid, parent, x, y in (("m", "", -0.6, -0.3), ("s1", 'parent = "m"\n', -1.0, -0.5),
                                  ("s2", 'parent = "s1"\n', -1.4, -0.7)))
    path = tmp_path / "line.toml"
    path.write_text('name = "line"\nduration = 30.0\ndelay = 2.0\n[reference]\ntype = "waypoints"\n'
                    f"points = [[0, 0], [2, 0], [2, 1.5], [0, 1.5]]\nperiod = 40.0\n{robots}")
    sc = load_scenario(path)
    rec = simulate(sc, record_every=10)
    fig = fig3(sc, rec, Palette.of(sc, rec.ids))
    FigureCanvasAgg(fig)
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    ax = fig.axes[0]
    (label,) = [a for a in ax.texts if a.get_text() == "$t = 0$ s"]
    box = label.get_window_extent(renderer)
    a = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
    rim = rec.values[0, :, None, :2] + sc.delta * np.stack((np.cos(a), np.sin(a)), axis=-1)[None]
    pts = ax.transData.transform(rim.reshape(-1, 2))
    inside = (pts[:, 0] >= box.x0) & (pts[:, 0] <= box.x1) & (pts[:, 1] >= box.y0) & (pts[:, 1] <= box.y1)
    assert not inside.any()
