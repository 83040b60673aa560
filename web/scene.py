"""The dashboard's 3-D scene, in a few batched viser nodes whatever the number of robots.

bodies    one batched mesh: a dart per robot, pointing along its heading, coloured by depth (grey when dead)
ghosts    one batched mesh: a faint dart at each follower's target g (its parent's pose T s ago)
circles   one batched mesh: each robot's delta disc outline, red while it is in a pair closer than 2 delta
links     one line-segments node: follower -> parent
trails    one line-segments node: the last 20 s of every robot (sent in full at TRAIL_HZ), plus one node of
          "trail heads": the points added since and on to each body (every frame)
labels    one label per robot (its id), moved only when its robot moved visibly
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from web.model import DEAD_STATES, GREY, RED, SwarmModel, faded, heading_wxyz, reference_polyline
from web.viser_fast import FastProps, Mover, label_mover, set_position

Z_BODY = 0.01  # bodies float just above the ground so that the grid never hides them
Z_LINES = 0.004
LABEL_MOVE = 0.01  # m: a label is moved once its robot has moved this much (each move is one message)
LABEL_BUDGET = 25  # labels moved per frame at most
ELEVATION = math.atan2(0.85, 0.5)  # the camera's tilt, down from the horizontal (59.5 degrees)
VIEW_FILL = 0.9  # of the canvas's half-width and half-height, what the framed points may take: 10 % to spare
# Directions the camera may look along (from +x, counter-clockwise).  pi/2, +y up the screen as on a map, is kept
# unless another shows the path TURN_GAIN times as large or larger: a large formation's long start line is framed
# along the canvas's long side, with the path at its near end; the paper's figure eight stays upright.
AZIMUTHS = np.radians(np.arange(0.0, 360.0, 5.0))
TURN_GAIN = 1.5


def dart_mesh(length: float, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat arrowhead along +x centred on the origin: vertices (8, 3) and faces (12, 3)."""
    outline = np.array([(0.6 * length, 0.0), (-0.4 * length, 0.5 * width), (-0.15 * length, 0.0),
                        (-0.4 * length, -0.5 * width)])
    bottom = np.column_stack((outline, np.zeros(4)))
    top = np.column_stack((outline, np.full(4, height)))
    v = np.vstack((bottom, top))
    faces = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7)]  # the two faces of the (concave) dart
    for i in range(4):
        j = (i + 1) % 4
        faces += [(i, j, 4 + j), (i, 4 + j, 4 + i)]
    return v.astype(np.float32), np.array(faces, dtype=np.uint32)


def ring_mesh(radius: float, width: float, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A flat annulus of outer radius ``radius`` in the xy plane: vertices (2S, 3), faces (2S, 3)."""
    a = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    outer = np.column_stack((radius * np.cos(a), radius * np.sin(a), np.zeros(segments)))
    inner = np.column_stack(((radius - width) * np.cos(a), (radius - width) * np.sin(a), np.zeros(segments)))
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [(i, j, segments + j), (i, segments + j, segments + i)]
    return np.vstack((outer, inner)).astype(np.float32), np.array(faces, dtype=np.uint32)


def nice_step(x: float) -> float:
    """The 1-2-5 number nearest above x (grid cells)."""
    e = 10.0 ** math.floor(math.log10(max(x, 1e-6)))
    return next(m * e for m in (1, 2, 5, 10) if m * e >= x)


def _segments3(segs2: np.ndarray, z: float) -> np.ndarray:
    """(S, 2, 2) -> (S, 2, 3) at height z; an empty set becomes one invisible zero-length segment."""
    if len(segs2) == 0:
        return np.zeros((1, 2, 3), dtype=np.float32)
    out = np.empty((len(segs2), 2, 3), dtype=np.float32)
    out[..., :2] = segs2
    out[..., 2] = z
    return out


def view_axes(azimuth: float, elevation: float) -> np.ndarray:
    """(3, 3) the canvas's right, its up and the view's direction, in the world, of a camera looking along
    ``azimuth`` (from +x, counter-clockwise) and down by ``elevation``."""
    d = np.array([math.cos(azimuth) * math.cos(elevation), math.sin(azimuth) * math.cos(elevation),
                  -math.sin(elevation)])
    r = np.array([math.sin(azimuth), -math.cos(azimuth), 0.0])
    return np.stack((r, np.cross(r, d), d))


def on_ground(points: np.ndarray) -> np.ndarray:
    """Ground points (P, 2) as (P, 3), at z = 0."""
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.column_stack((xy, np.zeros(len(xy))))


def frame_points(points: np.ndarray, aspect: float, fov: float, azimuth: float = math.pi / 2,
                 elevation: float = ELEVATION, fill: float = VIEW_FILL) -> tuple[np.ndarray, np.ndarray]:
    """The camera's position and its look-at point (on the ground, the canvas's centre) nearest to the ground
    points (P, 2) that keep them all within ``fill`` of a canvas ``aspect`` (width / height) wide with a vertical
    field of view ``fov``, looking along ``azimuth`` and down by ``elevation``."""
    r, u, d = view_axes(azimuth, elevation)
    p = on_ground(points)
    a, b = math.tan(0.5 * fov) * aspect * fill, math.tan(0.5 * fov) * fill
    # A point p is in view of a camera at C when |(p - C).r| <= a (p - C).d and |(p - C).u| <= b (p - C).d: for
    # each side n of the view's pyramid, n.C >= max over p of n.p, linear in C = x r + y u + z d.  The nearest
    # camera (largest z) sits midway between the points' extremes along r and u; the tighter pair of sides sets z.
    h = [float((p @ n).max()) for n in (r - a * d, -r - a * d, u - b * d, -u - b * d)]
    z = min(-(h[0] + h[1]) / (2 * a), -(h[2] + h[3]) / (2 * b))
    cam = 0.5 * (h[0] - h[1]) * r + 0.5 * (h[2] - h[3]) * u + z * d
    return cam, cam + d * (-cam[2] / d[2])


def screen_share(points: np.ndarray, cam: np.ndarray, axes: np.ndarray, aspect: float, fov: float) -> float:
    """The share of the canvas's area that the box around the ground points (P, 2) takes, seen from ``cam``
    (``axes``: ``view_axes``)."""
    rel = on_ground(points) - cam
    x, y, z = axes @ rel.T
    t = math.tan(0.5 * fov)
    return float(np.ptp(x / z) * np.ptp(y / z) / (4 * t * t * aspect))


def best_view(points: np.ndarray, focus: np.ndarray, aspect: float, fov: float,
              elevation: float = ELEVATION) -> tuple[np.ndarray, np.ndarray]:
    """``frame_points`` of ``points`` looking along the AZIMUTHS direction that shows ``focus`` (the path) largest:
    pi/2 unless another shows it TURN_GAIN times as large."""
    def share(azimuth: float) -> tuple[float, tuple[np.ndarray, np.ndarray]]:
        view = frame_points(points, aspect, fov, azimuth, elevation)
        return screen_share(focus, view[0], view_axes(azimuth, elevation), aspect, fov), view

    upright, view = share(math.pi / 2)
    best, turned = max((share(float(az)) for az in AZIMUTHS), key=lambda sv: sv[0])
    return turned if best >= TURN_GAIN ** 2 * upright > 0 else view


def reset_view_to(client: Any, position: Any, look_at: Any) -> bool:
    """Make ``client``'s "Reset View" (viser's control panel) go back to this view: the initial camera's messages,
    sent to that browser alone (``ViserServer.initial_camera`` sends them to all, and one framing does not fit
    every canvas). Its live camera stays where it is: the browser moves it for the first initial camera only, and
    the shared one came before.  False if this viser has no such per-browser channel (its Reset View then goes
    back to the shared framing)."""
    try:
        from viser import _messages

        queue = client._websock_connection.queue_message
        (px, py, pz), (lx, ly, lz) = (float(v) for v in position), (float(v) for v in look_at)
        queue(_messages.SetCameraPositionMessage((px, py, pz), initial=True))
        queue(_messages.SetCameraLookAtMessage((lx, ly, lz), initial=True))
    except (ImportError, AttributeError, TypeError, ValueError):
        return False
    return True


class Scene:
    """Builds the scene once per set of robots and updates it from a SwarmModel every frame."""

    def __init__(self, server: Any, model: SwarmModel, reference: object | None, duration: float,
                 show_labels: bool = True) -> None:
        self.server, self.model = server, model
        self.delta = model.delta
        self.version = -1
        self.handles: dict[str, Any] = {}
        self.labels: dict[str, Any] = {}
        self.label_list: list[Any] = []
        self.label_at: np.ndarray | None = None
        self.move_label: Mover = set_position
        self.trails_drawn: np.ndarray | None = None  # each trail's points added when the trails were last sent
        self.show_labels = show_labels
        self.last_colors: np.ndarray | None = None
        self.last_ring_colors: np.ndarray | None = None
        self.last_scales: np.ndarray | None = None
        self.last_ghost_scales: np.ndarray | None = None
        self.pairs = np.zeros((0, 2), dtype=np.int64)
        self.path = np.zeros((0, 2))
        # Where the robots are (their start poses until their first samples): set each frame, read by fit_view in
        # viser's threads (a new array each time, never one changed in place).
        self.robot_xy = np.array([tr.start[:2] for tr in model.tracks.values() if tr.start is not None]).reshape(-1, 2)
        self._static(reference, duration)

    # --- static parts ---

    def _static(self, reference: object | None, duration: float) -> None:
        """Ground grid, reference path and initial camera."""
        sc = self.server.scene
        sc.set_up_direction("+z")
        pts = np.zeros((0, 2))
        if reference is not None:
            pts = self.path = reference_polyline(reference, duration)
            ring = np.concatenate((pts, pts[:1]))
            segs = np.stack((ring[:-1], ring[1:]), axis=1)
            sc.add_line_segments("/reference", _segments3(segs, Z_LINES * 0.5), colors=(120, 130, 150),
                                 thickness=2.0, thickness_units="screen")
        starts = [tr.start[:2] for tr in self.model.tracks.values() if tr.start is not None]
        allpts = np.vstack([pts, *(np.array(starts).reshape(-1, 2),)]) if starts or len(pts) else np.zeros((1, 2))
        lo, hi = allpts.min(axis=0), allpts.max(axis=0)
        cx, cy = (lo + hi) / 2
        size = float(max(hi - lo)) + 4 * self.delta + 0.2
        cell = nice_step(size / 12)
        side = math.ceil(size * 2.5 / (5 * cell)) * 5 * cell
        sc.add_grid("/ground", width=side, height=side, plane="xy", cell_size=cell, section_size=cell * 5,
                    position=(float(cx), float(cy), 0.0), cell_color=(222, 225, 231),
                    section_color=(186, 191, 201), shadow_opacity=0.0, plane_color=(250, 251, 252),
                    plane_opacity=1.0)
        cam = self.server.initial_camera
        # For a square canvas, +y up: what a browser shows first; fit_view frames each one's for its canvas, and
        # makes that where its "Reset View" goes back to.
        position, look_at = frame_points(self.view_points(), 1.0, float(cam.fov))
        cam.position = tuple(float(v) for v in position)
        cam.look_at = tuple(float(v) for v in look_at)
        cam.up = (0.0, 0.0, 1.0)

    def view_points(self) -> np.ndarray:
        """(P, 2) what a view must show: the path and where the robots are, each robot with its delta disc and a
        little room around it, and that much room around their middle (a lone robot, or a reference at rest, is
        not framed from a centimetre away)."""
        pad = 2.0 * self.delta + 0.1
        corners = np.array([(-pad, -pad), (-pad, pad), (pad, -pad), (pad, pad)])
        robots = (self.robot_xy[:, None, :] + corners[None, :, :]).reshape(-1, 2)
        pts = np.vstack((self.path, robots))
        middle = 0.5 * (pts.min(axis=0) + pts.max(axis=0)) if len(pts) else np.zeros(2)
        return np.vstack((pts, middle + corners))

    def fit_view(self, client: Any) -> None:
        """Frame the path and the robots for a newly connected browser's canvas, once: as near as it all fits,
        looking along the direction that shows it largest (``best_view``).  Framed for a square canvas alone, the
        long start line of a large formation was tiny between the side panels of a window narrower than ~1400 px
        (taller than wide), its labels on top of each other."""
        fitted: list[tuple[Any, Any]] = []  # the view it was given
        reset_set: list[bool] = []
        initial = np.asarray(self.server.initial_camera.position, dtype=float)

        def on_camera(cam: Any) -> None:
            if fitted and not reset_set and np.allclose(cam.position, fitted[0][0], rtol=1e-4, atol=1e-4):
                # The browser reports the fitted view: it has it.  Only now its Reset View is set there, since viser
                # keeps only the newest of the camera messages still waiting to go (the live move would be lost).
                reset_set.append(reset_view_to(client, *fitted[0]))
                return
            # The browser reports its default camera first, then the initial one: fit that one, not a user's view.
            if fitted or cam.image_width <= 0 or cam.image_height <= 0 or not np.allclose(cam.position, initial):
                return
            points = self.view_points()
            focus = self.path if len(self.path) else points
            position, look_at = best_view(points, focus, float(cam.aspect), float(cam.fov))
            fitted.append((position, look_at))
            with client.atomic():
                cam.position = position  # (viser moves the look-at point along with it: set after)
                cam.look_at = look_at

        client.camera.on_update(on_camera)

    # --- batched nodes ---

    def _rebuild(self) -> None:
        """(Re)create the batched nodes for the current set of robots."""
        sc = self.server.scene
        for h in [*self.handles.values(), *self.labels.values()]:
            h.remove()
        self.handles, self.labels, self.label_list, self.label_at = {}, {}, [], None
        m = self.model
        n = max(1, len(m.tracks))
        d = self.delta
        body_v, body_f = dart_mesh(2.0 * d, 1.2 * d, 0.2 * d)
        ring_v, ring_f = ring_mesh(d, 0.12 * d)
        colors = m.colors() if m.tracks else np.array([GREY], dtype=np.uint8)
        zero_q = np.tile((1.0, 0.0, 0.0, 0.0), (n, 1))
        zero_p = np.zeros((n, 3))
        self.handles["ghosts"] = sc.add_batched_meshes_simple(
            "/ghosts", body_v * np.float32(0.9), body_f, zero_q, zero_p, batched_scales=np.zeros(n),
            batched_colors=colors, opacity=0.35, flat_shading=True, side="double", cast_shadow=False,
            receive_shadow=False, lod="off")
        # Before any robot is known the nodes hold one placeholder, which must not show (a ring at the origin did).
        self.handles["circles"] = sc.add_batched_meshes_simple(
            "/circles", ring_v, ring_f, zero_q, zero_p + np.array((0.0, 0.0, Z_LINES)), batched_colors=colors,
            batched_scales=None if m.tracks else np.zeros(n), flat_shading=True, side="double", cast_shadow=False,
            receive_shadow=False, lod="off", material="toon3")
        self.handles["bodies"] = sc.add_batched_meshes_simple(
            "/bodies", body_v, body_f, zero_q, zero_p, batched_scales=np.zeros(n), batched_colors=colors,
            flat_shading=True, side="double", cast_shadow=False, receive_shadow=False, lod="off", material="toon3")
        self.handles["links"] = sc.add_line_segments("/links", _segments3(np.zeros((0, 2, 2)), Z_LINES),
                                                     colors=(110, 110, 120), thickness=1.2, thickness_units="screen")
        self.handles["trails"] = sc.add_line_segments("/trails", _segments3(np.zeros((0, 2, 2)), Z_LINES),
                                                      colors=(200, 200, 200), thickness=2.0, thickness_units="screen")
        self.handles["heads"] = sc.add_line_segments("/trail_heads", _segments3(np.zeros((0, 2, 2)), Z_LINES),
                                                     colors=(200, 200, 200), thickness=2.0, thickness_units="screen")
        self.handles = {k: FastProps(h) for k, h in self.handles.items()}  # assigned every frame: see viser_fast
        if self.show_labels:
            for rid in m.tracks:
                self.labels[rid] = sc.add_label(f"/labels/{rid}", rid, position=(0.0, 0.0, 0.0),
                                                anchor="bottom-left", font_screen_scale=1.15, visible=False)
            self.label_list = list(self.labels.values())
            if self.label_list:
                self.move_label = label_mover(self.server, self.label_list[0])
        self.last_colors = self.last_ring_colors = self.last_scales = self.last_ghost_scales = None
        self.trails_drawn = None
        self.version = m.version

    # --- per frame ---

    def update(self, now: float, trails: bool) -> None:
        """One frame: bodies, ghosts, circles, links, labels; the full trails too when ``trails``."""
        m = self.model
        if self.version != m.version:
            self._rebuild()
            trails = True
        if not m.tracks:
            return
        q, has = m.poses()
        self.robot_xy = q[has, :2]
        m.sample_trails(q)
        states = m.states(now)
        dead = np.array([s in DEAD_STATES for s in states], dtype=bool)
        stale = np.array([s in ("stale", "lost", "no router") for s in states], dtype=bool)
        hold = np.array([s == "hold" for s in states], dtype=bool)
        colors = m.colors()
        if dead.any() or stale.any() or hold.any():
            colors = colors.astype(np.float64)
            colors[stale] = faded(colors[stale], 0.45, GREY)
            # Braking too, but only because its parent does: a lighter fade, so that the robot whose own link
            # failed (stale) stands out from the ones waiting behind it.
            colors[hold] = faded(colors[hold], 0.25, GREY)
            colors[dead] = GREY
            colors = colors.astype(np.uint8)
        self.pairs, close = m.update_close_pairs(now, q, has, states)
        qq = np.where(has[:, None], q, 0.0)
        pos = np.column_stack((qq[:, :2], np.full(len(qq), Z_BODY)))
        h = self.handles
        h["bodies"].batched_positions = pos
        h["bodies"].batched_wxyzs = heading_wxyz(qq[:, 2])
        scales = has.astype(np.float32)
        if self.last_scales is None or not np.array_equal(scales, self.last_scales):
            h["bodies"].batched_scales = scales
            self.last_scales = scales
        if self.last_colors is None or not np.array_equal(colors, self.last_colors):
            h["bodies"].batched_colors = colors
            h["ghosts"].batched_colors = colors
            self.last_colors = colors
        ring_colors = faded(colors, 0.35).astype(np.uint8)
        ring_colors[close] = RED
        if self.last_ring_colors is None or not np.array_equal(ring_colors, self.last_ring_colors):
            h["circles"].batched_colors = ring_colors
            self.last_ring_colors = ring_colors
        pos[:, 2] = Z_LINES
        h["circles"].batched_positions = pos
        g, has_g = m.targets()
        gg = np.where(has_g[:, None], g, 0.0)
        ghost_scales = (has_g & ~dead).astype(np.float32)
        h["ghosts"].batched_positions = np.column_stack((gg[:, :2], np.full(len(gg), Z_BODY * 0.5)))
        h["ghosts"].batched_wxyzs = heading_wxyz(gg[:, 2])
        if self.last_ghost_scales is None or not np.array_equal(ghost_scales, self.last_ghost_scales):
            h["ghosts"].batched_scales = ghost_scales
            self.last_ghost_scales = ghost_scales
        h["links"].points = _segments3(m.link_segments(q, has), Z_LINES)
        self._update_trails(colors, q, has, full=trails)
        self._update_labels(q, has)

    def _update_trails(self, colors: np.ndarray, q: np.ndarray, has: np.ndarray, full: bool) -> None:
        """The full trails when ``full`` (they are most of the scene's bytes); every frame, the "heads": the trail
        points added since, and on to the bodies."""
        h = self.handles
        trails = self.model.trails
        if full or self.trails_drawn is None:  # (a new set of robots rebuilds the scene: None)
            segs, cols = self.model.trail_segments(colors)
            h["trails"].points = _segments3(segs, Z_LINES)
            h["trails"].colors = cols.astype(np.uint8) if len(segs) else np.array((200, 200, 200), dtype=np.uint8)
            self.trails_drawn = trails.added.copy()
        segs, robot = trails.tail_segments(self.trails_drawn, q[:, :2], has)
        h["heads"].points = _segments3(segs, Z_LINES)
        if len(robot):
            c = faded(colors[robot], 0.1).astype(np.uint8)
            h["heads"].colors = np.stack((c, c), axis=1)
        else:
            h["heads"].colors = np.array((200, 200, 200), dtype=np.uint8)

    def _update_labels(self, q: np.ndarray, has: np.ndarray) -> None:
        """Move the labels whose robots moved more than LABEL_MOVE, the farthest first, at most LABEL_BUDGET a
        frame (each move is one message: with 100 robots a label follows its robot at ~5 Hz, not 20)."""
        if not self.labels:
            return
        if self.label_at is None or len(self.label_at) != len(q):
            self.label_at = np.full((len(q), 2), np.inf)
        moved = np.hypot(*(q[:, :2] - self.label_at).T)
        moved[~has] = -1.0
        due = np.flatnonzero(moved > LABEL_MOVE)
        if len(due) > LABEL_BUDGET:
            due = due[np.argsort(-moved[due])[:LABEL_BUDGET]]
        for i in due:
            lab = self.label_list[i]
            self.move_label(lab, (float(q[i, 0]) + 0.7 * self.delta, float(q[i, 1]) + 0.7 * self.delta, Z_BODY))
            if not np.isfinite(self.label_at[i, 0]):
                lab.visible = True
            self.label_at[i] = q[i, :2]
