"""``swarm sim --plot``: fig3.png .. fig6.png of a run, laid out as the paper's Figures 3 to 6.

* fig3: (a) the robots' paths in the plane with the reference path dashed, and each robot drawn (a
  triangle along its heading inside its circle of radius delta) at t = 0, 20, 40 and 60 s; (b) their
  orientation theta(t), unwrapped;
* fig4: the tracking errors e1, e2, e3 (as recorded: in each robot's own frame, eq. (9));
* fig5: the observation errors q~ = q^ - q of each follower's observer of its parent;
* fig6: the control inputs nu and omega.

Figures are drawn on ``matplotlib.figure.Figure`` objects with the Agg canvas: no pyplot, no display,
no global state.  Up to ``FEW_ROBOTS`` robots get one colour and one legend entry each; a larger
(generated) formation is coloured by depth in the tree, its lines drawn as one collection per axes.
Series are decimated to about ``MAX_POINTS`` points, fewer when there are many robots: paths by even
strides, time series by keeping each bucket's minimum and maximum (``envelope``) so spikes survive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from swarm.record import Records
from swarm.reference import reference_state
from swarm.scenario import Scenario
from swarm.types import Array

if TYPE_CHECKING:  # only the type checker reads it
    from matplotlib.typing import RcKeyType

Index: TypeAlias = np.ndarray[Any, np.dtype[np.integer[Any]]]
"""Row or robot indices (any integer type numpy gives them)."""

FEW_ROBOTS = 12  # up to this many robots: one colour and one legend entry per robot
MAX_POINTS = 4000  # points per series after decimation
MAX_TOTAL_POINTS = 400_000  # points per axes over all robots (many robots: fewer points each)
SNAPSHOT_TIMES = (0.0, 20.0, 40.0, 60.0)  # s: the robots drawn in fig3 (a), as in the paper
DPI = 150

STYLE: dict[RcKeyType, Any] = {
    "font.family": "serif",
    "mathtext.fontset": "dejavuserif",
    "font.size": 9.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "axes.grid": True,
    "grid.color": "0.85",
    "grid.linewidth": 0.5,
    "axes.linewidth": 0.7,
    "lines.linewidth": 1.0,
    "legend.frameon": False,
    "savefig.facecolor": "white",
    "figure.facecolor": "white",
}


@dataclass(frozen=True)
class Palette:
    """How robots are told apart: a colour each, and either one legend label each or a depth scale."""

    colors: Array  # (N, 4) RGBA
    labels: tuple[str, ...] | None  # per robot, or None when coloured by depth
    depth: Index  # (N,) depth in the tree
    cmap: ListedColormap | None  # by depth only
    many: bool

    @classmethod
    def of(cls, sc: Scenario, ids: Sequence[str]) -> Palette:
        order = [sc.tree.index(rid) for rid in ids]
        depth = np.asarray(sc.tree.depth(), dtype=np.int64)[order]
        n = len(ids)
        if n <= FEW_ROBOTS:
            # The root (the paper's master) in black, the others in tab10 (tab20) order without its greys.
            followers = int((depth > 0).sum())
            base = mpl.colormaps["tab10" if followers <= 9 else "tab20"]
            greys = (7,) if followers <= 9 else (14, 15)
            cycle = [base(i) for i in range(base.N) if i not in greys]
            colors = np.zeros((n, 4))
            colors[:, 3] = 1.0
            colors[depth > 0] = np.array(cycle[:followers]).reshape(followers, 4)
            return cls(colors=colors, labels=tuple(ids), depth=depth, cmap=None, many=False)
        levels = int(depth.max()) + 1
        cmap = ListedColormap(mpl.colormaps["viridis"](np.linspace(0.0, 0.9, levels)))
        return cls(colors=cmap(depth), labels=None, depth=depth, cmap=cmap, many=True)

    def legend(self, fig: Figure, members: Index | None = None, extra: Sequence[Line2D] = ()) -> None:
        """One legend above the axes for the robots ``members`` (default all), or a depth colour bar."""
        cols = np.arange(len(self.depth)) if members is None else np.asarray(members, dtype=np.int64)
        if not len(cols):
            return
        if not self.many:
            assert self.labels is not None
            handles = [Line2D([], [], color=self.colors[i], label=self.labels[i]) for i in cols]
        else:
            assert self.cmap is not None
            levels = int(self.depth.max()) + 1
            counts = np.bincount(self.depth[cols], minlength=levels)
            if levels > 8:
                self._colorbar(fig, levels)
                handles = []
            else:
                handles = [
                    Line2D([], [], color=self.cmap(d), label=f"depth {d} ({counts[d]})" if d else "root")
                    for d in range(levels)
                    if counts[d]
                ]
        handles += list(extra)
        if handles:
            fig.legend(handles=handles, loc="outside upper center", ncols=min(len(handles), 7))

    def _colorbar(self, fig: Figure, levels: int) -> None:
        sm = mpl.cm.ScalarMappable(norm=Normalize(-0.5, levels - 0.5), cmap=self.cmap)
        bar = fig.colorbar(sm, ax=fig.axes, shrink=0.8, pad=0.02, aspect=40)
        bar.locator = MaxNLocator(integer=True)
        bar.update_ticks()
        bar.set_label("depth in the formation tree")


def points_per_series(n_robots: int) -> int:
    """About MAX_POINTS, fewer when many robots share an axes."""
    return max(200, min(MAX_POINTS, MAX_TOTAL_POINTS // max(1, n_robots)))


def decimation(n_rows: int, n_robots: int) -> Index:
    """Evenly spaced row indices, about ``points_per_series`` of them, first and last kept (for paths)."""
    target = points_per_series(n_robots)
    if n_rows <= target:
        return np.arange(n_rows)
    stride = math.ceil(n_rows / target)
    idx = np.arange(0, n_rows, stride)
    return idx if idx[-1] == n_rows - 1 else np.append(idx, n_rows - 1)


def envelope(t: Array, y: Array, target: int) -> tuple[Array, Array]:
    """Min-max decimation of time series y (R, N) to about ``target`` points each: in each bucket of rows
    every column keeps its smallest and its largest sample (or a NaN), in time order, so a one-tick spike
    survives.

    Returns (times, values), both (P, N): the kept rows differ between columns.
    """
    n_rows, n = y.shape
    if n_rows <= target:
        return np.broadcast_to(t[:, None], y.shape), y
    size = math.ceil(n_rows / max(1, target // 2))
    full = n_rows // size * size
    blocks = y[:full].reshape(-1, size, n)
    gap = np.isnan(blocks)
    lo = np.where(gap, np.inf, blocks).argmin(axis=1)
    hi = np.where(gap, -np.inf, blocks).argmax(axis=1)
    hi = np.where(gap.any(axis=1), gap.argmax(axis=1), hi)  # a gap in the record stays a break in the line
    base = (np.arange(len(blocks)) * size)[:, None]
    pairs = np.stack((base + np.minimum(lo, hi), base + np.maximum(lo, hi)), axis=1).reshape(-1, n)
    tail = np.broadcast_to(np.arange(full, n_rows)[:, None], (n_rows - full, n))
    ends = np.zeros((1, n), dtype=np.int64)
    idx = np.concatenate((ends, pairs, tail, ends + n_rows - 1))
    return t[idx], np.take_along_axis(y, idx, axis=0)


def _series(ax: Axes, x: Array, y: Array, pal: Palette, members: Index | None = None, lw: float = 1.0) -> None:
    """One line per robot (columns of y, or of x too when x is 2-D); ``members`` selects robots."""
    cols = np.arange(y.shape[1]) if members is None else members
    xs = x if x.ndim == 2 else np.broadcast_to(x[:, None], y.shape)
    if not pal.many:
        for j in reversed(range(len(cols))):  # the root (first) on top
            ax.plot(xs[:, j], y[:, j], color=pal.colors[cols[j]], lw=lw, solid_joinstyle="round")
        return
    segs = np.stack((xs.T, y.T), axis=-1)  # (robots, points, 2)
    # Deepest first, so the root and its children stay on top.
    order = np.argsort(-pal.depth[cols], kind="stable")
    lc = LineCollection(list(segs[order]), colors=pal.colors[cols][order], linewidths=0.6 * lw, alpha=0.8)
    ax.add_collection(lc)
    ax.autoscale_view()


def _unit_shapes(n_circle: int = 32) -> tuple[Array, Array]:
    """A triangle pointing along +x and a circle, both in units of delta."""
    tri = np.array([[0.85, 0.0], [-0.55, 0.5], [-0.55, -0.5]])
    a = np.linspace(0.0, 2.0 * np.pi, n_circle, endpoint=False)
    return tri, np.stack((np.cos(a), np.sin(a)), axis=-1)


def _draw_robots(ax: Axes, pose: Array, parent: Index, delta: float, pal: Palette) -> None:
    """The formation at one instant: each robot a filled triangle along its heading in its delta circle,
    and (few robots) a dotted link to its parent."""
    child = np.flatnonzero(parent >= 0) if not pal.many else np.zeros(0, dtype=np.int64)
    links = np.stack((pose[parent[child], :2], pose[child, :2]), axis=1)
    if len(links):
        ax.add_collection(
            LineCollection(list(links), colors="0.45", linewidths=0.6, linestyles=(0, (1, 1.5)), zorder=3)
        )
    tri, circle = _unit_shapes()
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    rot = np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), axis=-2)  # (N, 2, 2)
    tris = pose[:, None, :2] + delta * np.einsum("nij,pj->npi", rot, tri)
    circles = pose[:, None, :2] + delta * circle[None]
    lw = 0.5 if pal.many else 0.8
    ax.add_collection(PolyCollection(list(circles), facecolors="none", edgecolors=pal.colors, linewidths=lw, zorder=4))
    ax.add_collection(PolyCollection(list(tris), facecolors=pal.colors, edgecolors="none", zorder=5))


def _snapshot_rows(t: Array) -> list[tuple[float, int]]:
    """The recorded rows nearest the paper's snapshot times that fall within the run."""
    if len(t) == 0:
        return []
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    rows = []
    for ts in SNAPSHOT_TIMES:
        if ts < t[0] - 1e-9 or ts > t[-1] + step + 1e-9:  # the run's end is one record step after its last row
            continue
        k = int(np.clip(np.searchsorted(t, ts), 0, len(t) - 1))
        if k > 0 and abs(t[k - 1] - ts) < abs(t[k] - ts):
            k -= 1
        if abs(t[k] - ts) <= step + 1e-9:
            rows.append((ts, k))
    return rows


def _caption(fig: Figure, text: str) -> None:
    """The paper's caption under the figure (as the figure's x label, so the constrained layout makes room)."""
    fig.supxlabel(text, fontsize=9.5)


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.draw_without_rendering()  # the constrained layout, once; then freeze it so savefig draws only once more
    fig.set_layout_engine("none")
    fig.savefig(path, dpi=DPI)
    return path


def run_end(sc: Scenario, rec: Records) -> float:
    """The end of the time axes: the scenario's duration (the last row is one record step before it)."""
    return max(float(sc.duration), float(rec.t[-1]), 1e-9)


def unwrap_columns(theta: Array) -> Array:
    """np.unwrap down each robot's column, over its finite values only (a gap in a record stays a gap)."""
    out = theta.copy()
    for j in range(theta.shape[1]):
        ok = np.isfinite(theta[:, j])
        out[ok, j] = np.unwrap(theta[ok, j])
    return out


def _time_axes(fig: Figure, rows: int, t_end: float) -> list[Axes]:
    axes = list(fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0])
    axes[0].set_xlim(0.0, t_end)
    axes[-1].set_xlabel("$t$ [s]")
    return axes


def fig3(sc: Scenario, rec: Records, pal: Palette) -> Figure:
    fig = Figure(figsize=(10.0, 4.6), layout="constrained")
    ax_xy, ax_th = fig.subplots(1, 2, width_ratios=(1.05, 1.0))
    t = rec.t
    x, y = rec.column("x"), rec.column("y")
    t_end = run_end(sc, rec)
    tr = np.linspace(0.0, t_end, max(2, min(MAX_POINTS, math.ceil(t_end / sc.dt) + 1)))
    ref = reference_state(sc.reference, tr)
    ref_style: dict[str, Any] = {"color": "0.55", "ls": (0, (4, 3)), "lw": 0.9}
    idx = decimation(len(t), len(rec.ids))
    _series(ax_xy, x[idx], y[idx], pal)
    ax_xy.plot(ref.q[:, 0], ref.q[:, 1], zorder=3, **ref_style)
    pose = rec.values[:, :, 0:3]
    root = int(np.flatnonzero(pal.depth == 0)[0]) if (pal.depth == 0).any() else 0
    order = [sc.tree.index(rid) for rid in rec.ids]
    where = {j: i for i, j in enumerate(order)}
    parent = np.array([where.get(int(sc.tree.parent[j]), -1) for j in order], dtype=np.int64)
    centre = ref.q[:, :2].mean(axis=0)
    xy = np.concatenate((ref.q[:, :2], pose[:, :, :2].reshape(-1, 2)))
    xy = xy[np.isfinite(xy).all(axis=1)]
    span = float(np.ptp(xy, axis=0).max()) if len(xy) else 1.0
    room = []
    labels: list[tuple[Any, list[float]]] = []
    spots: list[tuple[Any, Array, Array, float]] = []
    snapshots = _snapshot_rows(t)
    for ts, k in snapshots:
        _draw_robots(ax_xy, pose[k], parent, sc.delta, pal)
        # The time beside the root, preferably on the side away from the middle of the path.
        at = pose[k, root, :2]
        away = at - centre
        away = away / n if (n := float(np.hypot(*away))) > 1e-9 else np.array([0.0, 1.0])
        gap = max(2.0 * sc.delta, 0.04 * span)
        label = ax_xy.annotate(f"$t = {ts:g}$ s", xy=(0.0, 0.0), fontsize=7.5, zorder=6,
                               bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
        _put_label(label, at, away, gap)
        labels.append((label, [ts]))
        spots.append((label, at, away, gap))
        room.append(at + away * (gap + 0.12 * span))  # about the label's extent, kept inside the axes
    if room:
        ax_xy.update_datalim(np.array(room))
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.autoscale_view()
    ax_xy.set_xlabel("$x$ [m]")
    ax_xy.set_ylabel("$y$ [m]")
    ax_xy.set_title("(a) Cartesian coordinates", loc="left")

    theta = unwrap_columns(rec.column("theta"))
    th_ref = np.unwrap(ref.q[:, 2])
    if np.isfinite(theta[0, root]):  # the reference on the 2 pi branch nearest the root's start
        th_ref += 2.0 * np.pi * np.round((theta[0, root] - th_ref[0]) / (2.0 * np.pi))
    _series(ax_th, *envelope(t, theta, points_per_series(len(rec.ids))), pal)
    ax_th.plot(tr, th_ref, zorder=3, **ref_style)
    ax_th.set_xlim(0.0, t_end)
    ax_th.set_xlabel("$t$ [s]")
    ax_th.set_ylabel(r"$\theta$ [rad]")
    ax_th.set_title("(b) Orientation", loc="left")
    pal.legend(fig, extra=[Line2D([], [], label=r"reference $q_{\rm r}$", **ref_style)])
    _caption(fig, "Fig. 3. Trajectory of the robots, (a) Cartesian coordinates and (b) orientation")
    FigureCanvasAgg(fig)
    fig.draw_without_rendering()  # the layout, so that the labels' extents are where they will be drawn
    drawn = np.concatenate((np.stack((x[idx], y[idx]), axis=-1).reshape(-1, 2), ref.q[:, :2],
                            _snapshot_outlines(pose, [k for _, k in snapshots], sc.delta)))
    _merge_overlapping(fig, labels)  # placed on their preferred sides, so that labels of one place join
    _place_labels(ax_xy, [s for s in spots if s[0] in ax_xy.texts], drawn[np.isfinite(drawn).all(axis=1)])
    return fig


def _put_label(label: Any, at: Array, direction: Array, gap: float) -> None:
    """The label ``gap`` from the point ``at`` in ``direction`` (a unit vector), aligned to extend away from it."""
    anchor = at + direction * gap
    label.xy = label.xyann = (float(anchor[0]), float(anchor[1]))  # the point and the text (no arrow: one place)
    label.set_ha("left" if direction[0] > 0.3 else "right" if direction[0] < -0.3 else "center")
    label.set_va("bottom" if direction[1] > 0.3 else "top" if direction[1] < -0.3 else "center")


LABEL_DIRECTIONS = 8  # sides of the root a snapshot's time label may go


def _place_labels(ax: Axes, spots: list[tuple[Any, Array, Array, float]], drawn: Array) -> None:
    """Each snapshot's time label on the side of its root where it covers the fewest drawn points (tracks,
    the reference, robots), ties going to the side nearest the one away from the middle of the path; a label
    that would leave the axes or cover a label placed before counts as covering everything.  Away from the
    middle alone, a label at a robot's start lands on the followers' tracks as they join the path."""
    renderer = ax.figure.canvas.get_renderer()  # type: ignore[attr-defined]
    points = ax.transData.transform(drawn) if len(drawn) else np.zeros((0, 2))
    frame = ax.get_window_extent(renderer)
    angles = 2.0 * np.pi * np.arange(LABEL_DIRECTIONS) / LABEL_DIRECTIONS
    placed: list[Any] = []
    for label, at, away, gap in spots:
        base = math.atan2(float(away[1]), float(away[0]))
        # The preferred side first, then the others by how far they turn from it.
        order = sorted(base + angles, key=lambda a: abs(math.remainder(a - base, 2.0 * math.pi)))
        best: tuple[int, Array] | None = None
        for a in order:
            direction = np.array([math.cos(a), math.sin(a)])
            _put_label(label, at, direction, gap)
            box = label.get_window_extent(renderer)
            inside = frame.contains(box.x0, box.y0) and frame.contains(box.x1, box.y1)
            clear = not any(box.overlaps(b) for b in placed)
            covered = len(points) + 1 if not (inside and clear) else int(np.count_nonzero(
                (points[:, 0] >= box.x0) & (points[:, 0] <= box.x1)
                & (points[:, 1] >= box.y0) & (points[:, 1] <= box.y1)))
            if best is None or covered < best[0]:
                best = (covered, direction)
            if covered == 0:
                break
        assert best is not None
        _put_label(label, at, best[1], gap)
        placed.append(label.get_window_extent(renderer))


def _snapshot_outlines(pose: Array, rows: list[int], delta: float) -> Array:
    """Points on the circles of the robots drawn at the snapshot rows: what a label should not cover."""
    _, circle = _unit_shapes(12)
    centres = pose[rows, :, :2].reshape(-1, 1, 2)
    return (centres + delta * np.concatenate((circle, np.zeros((1, 2))))[None]).reshape(-1, 2)


def _merge_overlapping(fig: Figure, labels: list[tuple[Any, list[float]]]) -> None:
    """A snapshot's time label that would cover an earlier one joins it ("t = 0, 60 s"): a run longer than the
    path's period brings the root back to about where it was.  The figure has been drawn once (its layout)."""
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    kept: list[tuple[Any, list[float], Any]] = []
    for label, times in labels:
        box = label.get_window_extent(renderer)
        first = next((k for k in kept if k[2].overlaps(box)), None)
        if first is None:
            kept.append((label, times, box))
            continue
        label.remove()
        first[1].extend(times)
        first[0].set_text(f"$t = {', '.join(f'{ts:g}' for ts in first[1])}$ s")


def _time_figure(
    sc: Scenario,
    rec: Records,
    pal: Palette,
    panels: Sequence[tuple[str, str, str]],
    caption: str,
    members: Index | None = None,
    first: int = 0,
    height: float = 6.4,
) -> Figure:
    """Stacked panels sharing t: (record column, panel title, y label) each; rows from ``first`` on."""
    fig = Figure(figsize=(7.0, height), layout="constrained")
    axes = _time_axes(fig, len(panels), run_end(sc, rec))
    cols = np.arange(len(rec.ids)) if members is None else members
    for ax, (name, title, ylabel) in zip(axes, panels, strict=True):
        ax.axhline(0.0, color="0.5", lw=0.5, zorder=0)
        if len(cols):
            y = rec.column(name)[first:, cols]
            _series(ax, *envelope(rec.t[first:], y, points_per_series(len(rec.ids))), pal, members=cols)
        ax.set_ylabel(ylabel)
        ax.set_title(title, loc="left")
    if members is not None and not len(cols):
        axes[0].text(0.5, 0.5, "no followers: nothing observed", transform=axes[0].transAxes, ha="center")
    pal.legend(fig, members=cols)
    _caption(fig, caption)
    return fig


def fig4(sc: Scenario, rec: Records, pal: Palette) -> Figure:
    return _time_figure(
        sc,
        rec,
        pal,
        [
            ("e1", "(a) $e_1$", "$e_1$ [m]"),
            ("e2", "(b) $e_2$", "$e_2$ [m]"),
            ("e3", "(c) $e_3$", "$e_3$ [rad]"),
        ],
        r"Fig. 4. Tracking errors in each robot's frame, $\xi = R(\theta)\,e$: (a) $e_1$, (b) $e_2$ and (c) $e_3$",
    )


def fig5(sc: Scenario, rec: Records, pal: Palette) -> Figure:
    followers = np.flatnonzero(pal.depth > 0)
    # Before its first parent sample a follower has no estimate (NaN): start at the first full row.
    finite = np.isfinite(rec.column("obs_x")[:, followers]).all(axis=1)
    first = int(np.argmax(finite)) if finite.any() else len(rec.t)
    return _time_figure(
        sc,
        rec,
        pal,
        [
            ("obs_x", r"(a) $\tilde q_1 = \hat x - x$", r"$\tilde q_1$ [m]"),
            ("obs_y", r"(b) $\tilde q_2 = \hat y - y$", r"$\tilde q_2$ [m]"),
            ("obs_theta", r"(c) $\tilde q_3 = \hat\theta - \theta$", r"$\tilde q_3$ [rad]"),
        ],
        "Fig. 5. Observation errors of each follower's observer of its parent,\n"
        r"(a) $\tilde q_1 = \hat x - x$, (b) $\tilde q_2 = \hat y - y$ and (c) $\tilde q_3 = \hat\theta - \theta$",
        members=followers,
        first=first,
    )


def fig6(sc: Scenario, rec: Records, pal: Palette) -> Figure:
    return _time_figure(
        sc,
        rec,
        pal,
        [
            ("v", r"(a) $\nu_i$", r"$\nu$ [m/s]"),
            ("omega", r"(b) $\omega_i$", r"$\omega$ [rad/s]"),
        ],
        r"Fig. 6. Control inputs, (a) $\nu_i$ and (b) $\omega_i$",
        height=4.8,
    )


def write_figures(sc: Scenario, rec: Records, out: Path) -> list[Path]:
    """Write fig3.png .. fig6.png of a run into ``out``; returns their paths in order.

    ``rec`` may hold the robots in any order (e.g. read back from a merged trajectory.csv) but needs at
    least one recorded tick.
    """
    if len(rec.t) == 0:
        raise ValueError("no recorded ticks to plot")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pal = Palette.of(sc, rec.ids)
    paths = []
    with mpl.rc_context(STYLE):
        for name, make in (("fig3", fig3), ("fig4", fig4), ("fig5", fig5), ("fig6", fig6)):
            paths.append(_save(make(sc, rec, pal), out / f"{name}.png"))
    return paths
