"""Scenario files (TOML): the formation, its gains, the reference path and the run's timing.

Every key is documented in the README.  A mistake raises ``ScenarioError`` whose one-line message names
the file and the key at fault, e.g. ``robot[2].parent: "s9" is not a robot``.
"""

from __future__ import annotations

import codecs
import datetime
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swarm.faults import FaultError, FaultSpec, fault_from_table, link_name, parse_fault, split_link
from swarm.formation import (
    MAX_GENERATED,
    TOPOLOGIES,
    Tree,
    TreeError,
    build_tree,
    generated_delays,
    generated_ids,
    generated_parents,
)
from swarm.messages import MAX_ABS, MAX_ID, key_chunk_problem
from swarm.observer import DEFAULT_GAINS, OBSERVER_KINDS, correction_step_growth
from swarm.reference import Circle, Lissajous, Reference, Waypoints, reference_state

DEFAULT_GAINS_K = (1.5, 2.0, 0.5)


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message is one line naming the key at fault.  A line break or other
    control character that the file put in a key or a value is shown escaped (\\n), so it stays one line."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


def one_line(text: str) -> str:
    """``text`` with its control characters escaped as Python writes them in a string (\\n, \\t, \\x1b)."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


@dataclass(frozen=True)
class ObserverSpec:
    type: str = "paper"
    lambda1: tuple[float, float, float] = (2.0, 2.0, 2.0)
    lambda2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    initial_error: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class NoiseSpec:
    position: float = 0.0
    heading: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class RobotSpec:
    id: str
    parent: str | None
    pose: tuple[float, float, float]
    gains: tuple[float, float, float]
    kappa: float
    alpha: float
    delay: float  # own T behind the parent; 0 for the root
    observer: ObserverSpec | None  # None for the root
    v_max: float = math.inf
    omega_max: float = math.inf
    noise: NoiseSpec | None = None


@dataclass(frozen=True)
class FailurePolicy:
    """What a follower does when its parent's samples stop (stale) or its parent dies (lost)."""

    stale_timeout: float = 0.5  # s of prediction past the parent's newest sample before braking
    brake_time: float = 1.0  # s to brake from the current input to a stop
    on_parent_loss: str = "stop"  # "stop": brake and wait; "reattach": follow the nearest living ancestor
    restart: bool = False  # the launcher restarts a robot that dies


PARENT_LOSS_POLICIES = ("stop", "reattach")


@dataclass(frozen=True)
class FormationSettings:
    """A [formation] table's settings for the robots it generates, which --robots N keeps (its own size and
    topology aside); a file of [[robot]] tables has none, and --robots takes the defaults."""

    gains: tuple[float, float, float] = DEFAULT_GAINS_K
    spacing: float | None = None  # m between generated starts; None: 3 delta
    observer: ObserverSpec = ObserverSpec()


@dataclass(frozen=True)
class Scenario:
    name: str
    duration: float
    dt: float
    delay: float
    alpha: float
    kappa: float
    delta: float
    reference: Reference
    robots: tuple[RobotSpec, ...]
    tree: Tree
    source: str = "<scenario>"
    warnings: tuple[str, ...] = field(default=())
    faults: tuple[FaultSpec, ...] = ()  # [[fault]] tables, in file order (swarm.faults)
    policy: FailurePolicy = FailurePolicy()
    formation: FormationSettings = FormationSettings()

    @property
    def ticks(self) -> int:
        """Number of control ticks: t_k = k dt for k = 0 .. ticks - 1."""
        return round(self.duration / self.dt)

    def robot(self, robot_id: str) -> RobotSpec:
        return self.robots[self.tree.index(robot_id)]


# --- value checkers: each returns the clean value or raises ScenarioError naming ``key`` -------------


def _fail(key: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{key}: {msg}")


def _number(
    raw: Any,
    key: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise _fail(key, f"expected a number, got {_show(raw)}")
    v = float(raw)
    if not math.isfinite(v):
        raise _fail(key, f"must be finite, got {raw}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise _fail(key, f"must be {'>' if lo_open else '>='} {lo:g}, got {raw}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise _fail(key, f"must be {'<' if hi_open else '<='} {hi:g}, got {raw}")
    return v


def _duration(raw: Any, key: str, dt: float) -> float:
    """A run's duration: at least one tick, and at most MAX_ABS s (11.6 days), as every message of the swarm
    carries its times within MAX_ABS (``swarm.messages``)."""
    v = _number(raw, key, lo=dt)
    if v > MAX_ABS:
        days = MAX_ABS / 86400.0
        raise _fail(key, f"at most {MAX_ABS:g} s ({days:.1f} days), the longest time the swarm's messages carry; "
                         f"got {raw}")
    return v


def _coordinate(v: float, key: str) -> float:
    """A pose's or a path's coordinate: within MAX_ABS, as every pose message of the swarm carries its numbers
    within MAX_ABS (``swarm.messages``); beyond it a child would reject all its parent's poses and wait forever."""
    if abs(v) > MAX_ABS:
        raise _fail(key, f"must be within ±{MAX_ABS:g}, the largest coordinate the swarm's messages carry; "
                         f"got {v:.12g}")
    return v


def _reach(key: str, reach: float, what: str, how: str = "") -> None:
    """Refuse a path that may reach ``reach`` (``what`` it is, ``how`` it is bounded) beyond MAX_ABS: the root
    would publish poses on it that every message check refuses."""
    if reach > MAX_ABS:
        raise _fail(key, f"{what} = {reach:.12g}{how}, beyond ±{MAX_ABS:g}, the largest coordinate the swarm's "
                         "messages carry")


def _robot_id(raw: Any, key: str) -> str:
    """A robot's id: a chunk of the swarm's Zenoh keys, a plain trajectory.csv cell, one side of a fault's
    "PARENT->CHILD" link (``swarm.faults.split_link``) and the id every message carries (at most MAX_ID long)."""
    rid = _str(raw, key)
    shown = json.dumps(rid)
    if any(c in rid for c in '/*$#? ,"\n\r'):
        raise _fail(key, f'{shown} may not contain "/", "*", "$", "#", "?", spaces (it is a Zenoh key), commas, '
                         'double quotes or line breaks (it is a trajectory.csv cell)')
    zenoh_problem = key_chunk_problem(rid)  # a swarm name's rules: of them, only the leading "@" is left here
    if zenoh_problem is not None:
        raise _fail(key, zenoh_problem)
    # split_link refuses these: the robot's own link name (and any --fault naming it) could not be parsed.
    if "->" in rid:
        raise _fail(key, f'{shown} may not contain "->" (it separates PARENT->CHILD in a link\'s name)')
    if any(c.isspace() for c in rid):
        raise _fail(key, f"{shown} may not contain whitespace (a link's name has none)")
    if len(rid) > MAX_ID:
        raise _fail(key, f"{shown} is {len(rid)} characters long: the swarm's messages carry ids of at most {MAX_ID}")
    return rid


def _int(raw: Any, key: str, lo: int, hi: int | None = None) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise _fail(key, f"expected an integer, got {_show(raw)}")
    if raw < lo:
        raise _fail(key, f"must be >= {lo}, got {raw}")
    if hi is not None and raw > hi:
        raise _fail(key, f"must be <= {hi}, got {raw}")
    return raw


def _str(raw: Any, key: str, choices: tuple[str, ...] | None = None) -> str:
    if raw is None:
        raise _fail(key, "missing: expected a non-empty string")
    if not isinstance(raw, str) or not raw:
        raise _fail(key, f"expected a non-empty string, got {_show(raw)}")
    if choices is not None and raw not in choices:
        raise _fail(key, f'{_show(raw)} is not one of {", ".join(choices)}')
    return raw


def _vector(raw: Any, key: str, n: int, **bounds: Any) -> tuple[float, ...]:
    if not isinstance(raw, list) or len(raw) != n:
        raise _fail(key, f"expected a list of {n} numbers, got {_show(raw)}")
    return tuple(_number(v, f"{key}[{i}]", **bounds) for i, v in enumerate(raw))


def _gain3(raw: Any, key: str) -> tuple[float, float, float]:
    """A diagonal gain: a positive scalar (the same on x, y, theta) or a list [x, y, theta]."""
    if isinstance(raw, list):
        v = _vector(raw, key, 3, lo=0.0, lo_open=True)
        return (v[0], v[1], v[2])
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise _fail(key, f"expected a number or a list of 3 numbers [x, y, theta], got {_show(raw)}")
    s = _number(raw, key, lo=0.0, lo_open=True)
    return (s, s, s)


def _table(raw: Any, key: str) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise _fail(key, f"expected a table, got {_show(raw)}")
    return raw


def _no_unknown(table: dict[str, Any], allowed: set[str], prefix: str) -> None:
    for k in table:
        if k not in allowed:
            raise _fail(f"{prefix}{k}", f"unknown key (known: {', '.join(sorted(allowed))})")


def _show(raw: Any) -> str:
    """A value as the file wrote it (TOML's true/false, quoted strings), or what it is."""
    if isinstance(raw, str):
        return json.dumps(raw, ensure_ascii=False)
    if isinstance(raw, bool):
        return "true" if raw else "false"
    if isinstance(raw, dict):
        return "a table"
    if isinstance(raw, list):
        return f"a list of {len(raw)}"
    if raw is None:
        return "nothing"
    if isinstance(raw, datetime.date | datetime.time):
        return f"a date or time ({raw.isoformat()})"
    return repr(raw)


# --- sections ----------------------------------------------------------------------------------------

_TOP = {"name", "duration", "dt", "delay", "alpha", "kappa", "delta", "reference", "robot", "formation", "fault",
        "stale_timeout", "brake_time", "on_parent_loss", "restart"}
_REF = {
    "lissajous": {"type", "amplitude", "frequency", "phase", "center"},
    "circle": {"type", "center", "radius", "omega", "phase"},
    "waypoints": {"type", "points", "period"},
}
_ROBOT = {"id", "parent", "pose", "gains", "kappa", "alpha", "delay", "observer", "limits", "noise"}
_FORMATION = {"topology", "robots", "branching", "gains", "observer", "spacing"}


def _reference(raw: Any) -> Reference:
    ref = _path(raw)
    _check_reach(ref)
    return ref


def _path(raw: Any) -> Reference:
    t = _table(raw, "reference")
    kind = _str(t.get("type"), "reference.type", tuple(_REF))
    _no_unknown(t, _REF[kind], "reference.")

    def pair(k: str, default: tuple[float, float], **b: Any) -> tuple[float, float]:
        v = _vector(t[k], f"reference.{k}", 2, **b) if k in t else default
        return (v[0], v[1])

    if kind == "lissajous":
        return Lissajous(
            amplitude=pair("amplitude", (1.0, 1.0)),
            frequency=pair("frequency", (0.2, 0.1), lo=0.0),
            phase=pair("phase", (0.0, 0.0)),
            center=pair("center", (0.0, 0.0)),
        )
    if kind == "circle":
        return Circle(
            center=pair("center", (0.0, 0.0)),
            radius=_number(t.get("radius", 1.0), "reference.radius", lo=0.0, lo_open=True),
            omega=_number(t.get("omega", 0.2), "reference.omega"),
            phase=_number(t.get("phase", 0.0), "reference.phase"),
        )
    pts_raw = t.get("points")
    if not isinstance(pts_raw, list) or len(pts_raw) < 3:
        raise _fail("reference.points", f"expected a list of at least 3 [x, y] points, got {_show(pts_raw)}")
    pts = tuple((lambda v: (v[0], v[1]))(_vector(p, f"reference.points[{i}]", 2)) for i, p in enumerate(pts_raw))
    period = _number(t.get("period", 60.0), "reference.period", lo=0.0, lo_open=True)
    try:
        return Waypoints(points=pts, period_s=period)
    except ValueError as exc:
        raise _fail("reference.points", str(exc)) from None


def _check_reach(ref: Reference) -> None:
    """Refuse a path that may leave |x|, |y| <= MAX_ABS, by a bound from its parameters (exact for a moving
    lissajous or circle: sin and cos reach +-1)."""
    if isinstance(ref, Waypoints):
        _check_waypoints_reach(ref)
        return
    assert isinstance(ref, Lissajous | Circle), ref
    for i, axis in enumerate("xy"):
        c = _coordinate(ref.center[i], f"reference.center[{i}]")
        if isinstance(ref, Lissajous):
            _reach(f"reference.amplitude[{i}]", abs(c) + abs(ref.amplitude[i]),
                   f"the path may reach |{axis}| = |center[{i}]| + |amplitude[{i}]|")
        else:
            _reach("reference.radius", abs(c) + ref.radius, f"the path may reach |{axis}| = |center[{i}]| + radius")


def _check_waypoints_reach(ref: Waypoints) -> None:
    """Every point within MAX_ABS, and the spline between them too (by ``Waypoints.segment_reach``)."""
    for i, p in enumerate(ref.points):
        for j, v in enumerate(p):
            _coordinate(v, f"reference.points[{i}][{j}]")
    n = len(ref.points)
    for i, row in enumerate(ref.segment_reach()):
        for a, axis in enumerate("xy"):
            _reach("reference.points", float(row[a]),
                   f"between points[{i}] and points[{(i + 1) % n}] the spline may reach |{axis}|",
                   f" (a bound: the larger |{axis}| of the two plus 4/27 of the segment's time times the sum of "
                   f"|d{axis}/dt| at its ends)")


def _observer(raw: Any, key: str) -> ObserverSpec:
    t = _table(raw, key)
    _no_unknown(t, {"type", "lambda1", "lambda2", "initial_error"}, f"{key}.")
    kind = _str(t.get("type", "paper"), f"{key}.type", tuple(OBSERVER_KINDS))
    l1, l2 = DEFAULT_GAINS[kind]
    init = _vector(t["initial_error"], f"{key}.initial_error", 3) if "initial_error" in t else (0.0, 0.0, 0.0)
    return ObserverSpec(
        type=kind,
        lambda1=_gain3(t.get("lambda1", l1), f"{key}.lambda1"),
        lambda2=_gain3(t.get("lambda2", l2), f"{key}.lambda2"),
        initial_error=(init[0], init[1], init[2]),
    )


def _robot(raw: Any, i: int, d: dict[str, float]) -> RobotSpec:
    key = f"robot[{i}]"
    t = _table(raw, key)
    _no_unknown(t, _ROBOT, f"{key}.")
    rid = _robot_id(t.get("id"), f"{key}.id")
    parent = _str(t["parent"], f"{key}.parent") if "parent" in t else None
    if "pose" not in t:
        raise _fail(f"{key}.pose", "missing: every robot needs its initial [x, y, theta]")
    pose = tuple(_coordinate(v, f"{key}.pose[{j}]") for j, v in enumerate(_vector(t["pose"], f"{key}.pose", 3)))
    gains = _vector(t["gains"], f"{key}.gains", 3, lo=0.0, lo_open=True) if "gains" in t else DEFAULT_GAINS_K
    limits = _table(t.get("limits", {}), f"{key}.limits")
    _no_unknown(limits, {"v", "omega"}, f"{key}.limits.")
    noise = None
    if "noise" in t:
        n = _table(t["noise"], f"{key}.noise")
        _no_unknown(n, {"position", "heading", "seed"}, f"{key}.noise.")
        noise = NoiseSpec(
            position=_number(n.get("position", 0.0), f"{key}.noise.position", lo=0.0),
            heading=_number(n.get("heading", 0.0), f"{key}.noise.heading", lo=0.0),
            seed=_int(n.get("seed", i), f"{key}.noise.seed", 0),
        )
    if parent is None:
        for k in ("observer", "delay"):
            if k in t:
                raise _fail(f"{key}.{k}", "the root has no parent: remove this key or give the robot a parent")
    return RobotSpec(
        id=rid,
        parent=parent,
        pose=(pose[0], pose[1], pose[2]),
        gains=(gains[0], gains[1], gains[2]),
        kappa=_number(t.get("kappa", d["kappa"]), f"{key}.kappa", lo=0.0, lo_open=True),
        alpha=_number(t.get("alpha", d["alpha"]), f"{key}.alpha", lo=0.0, hi=1.0, lo_open=True),
        delay=0.0 if parent is None else _number(t.get("delay", d["delay"]), f"{key}.delay", lo=d["dt"]),
        observer=None if parent is None else _observer(t.get("observer", {}), f"{key}.observer"),
        v_max=_number(limits.get("v", math.inf), f"{key}.limits.v", lo=0.0, lo_open=True)
        if "v" in limits
        else math.inf,
        omega_max=_number(limits.get("omega", math.inf), f"{key}.limits.omega", lo=0.0, lo_open=True)
        if "omega" in limits
        else math.inf,
        noise=noise,
    )


def generated_robots(
    reference: Reference,
    topology: str,
    n: int,
    *,
    delay: float,
    kappa: float,
    alpha: float,
    spacing: float,
    branching: int = 2,
    gains: tuple[float, float, float] = DEFAULT_GAINS_K,
    observer: ObserverSpec | None = None,
) -> list[RobotSpec]:
    """N robots in a generated formation, lined up behind the path's start, robot i with total delay i T."""
    parents = generated_parents(topology, n, branching)
    ids = generated_ids(n)
    delays = generated_delays(parents, delay)
    start = reference_state(reference, 0.0)
    x0, y0, th0 = (float(v) for v in start.q)
    back, side = np.array([-math.cos(th0), -math.sin(th0)]), np.array([-math.sin(th0), math.cos(th0)])
    robots = []
    for i in range(n):
        # Staggered line behind the start, so no two robots begin closer than `spacing`.
        p = np.array([x0, y0]) + back * spacing * (i + 1) + side * spacing * 0.5 * (1 if i % 2 else -1)
        robots.append(
            RobotSpec(
                id=ids[i],
                parent=None if parents[i] < 0 else ids[parents[i]],
                pose=(float(p[0]), float(p[1]), th0),
                gains=gains,
                kappa=kappa,
                alpha=alpha,
                delay=delays[i],
                observer=None if parents[i] < 0 else (observer or ObserverSpec()),
            )
        )
    return robots


def _formation(raw: Any, reference: Reference, d: dict[str, float]) -> tuple[list[RobotSpec], FormationSettings]:
    t = _table(raw, "formation")
    _no_unknown(t, _FORMATION, "formation.")
    topology = _str(t.get("topology"), "formation.topology", TOPOLOGIES)
    n = _int(t.get("robots"), "formation.robots", 1, MAX_GENERATED)
    branching = _int(t.get("branching", 2), "formation.branching", 1)
    gains = _vector(t["gains"], "formation.gains", 3, lo=0.0, lo_open=True) if "gains" in t else DEFAULT_GAINS_K
    spacing = _number(t["spacing"], "formation.spacing", lo=0.0, lo_open=True) if "spacing" in t else None
    obs = _observer(t["observer"], "formation.observer") if "observer" in t else ObserverSpec()
    settings = FormationSettings(gains=(gains[0], gains[1], gains[2]), spacing=spacing, observer=obs)
    robots = _generated(reference, topology, n, branching, d, settings)
    problem = _generated_pose_problem(robots)
    if problem is not None:
        raise _fail("formation", problem)
    return robots, settings


def _generated(reference: Reference, topology: str, n: int, branching: int, d: Mapping[str, Any],
               settings: FormationSettings) -> list[RobotSpec]:
    """The robots of a generated formation (a [formation] table, or --robots N) with ``settings``."""
    return generated_robots(
        reference,
        topology,
        n,
        delay=d["delay"],
        kappa=d["kappa"],
        alpha=d["alpha"],
        spacing=3.0 * d["delta"] if settings.spacing is None else settings.spacing,
        branching=branching,
        gains=settings.gains,
        observer=settings.observer,
    )


def _generated_pose_problem(robots: Sequence[RobotSpec]) -> str | None:
    """Why a generated robot would start beyond MAX_ABS (they line up behind the path's start, one spacing
    apart), or None: its pose messages would all be refused, as those of a [[robot]] pose beyond it."""
    for r in robots:
        x, y = r.pose[0], r.pose[1]
        if max(abs(x), abs(y)) > MAX_ABS:
            return (f"robot {r.id} would start at ({x:.12g}, {y:.12g}), beyond ±{MAX_ABS:g}, the largest coordinate "
                    "the swarm's messages carry")
    return None


def link_problem(link: str, tree: Tree) -> str | None:
    """Why a fault's link is not "*" nor a parent->child link of the tree, or None if it is one."""
    parents = {rid: None if p < 0 else tree.ids[p] for rid, p in zip(tree.ids, tree.parent.tolist(), strict=True)}
    return parents_link_problem(link, parents)


def parents_link_problem(link: str, parents: Mapping[str, str | None], where: str = "the formation",
                         robot: str = "a robot") -> str | None:
    """Why a fault's link is not "*" nor a parent->child pair of ``parents`` (each robot's id -> its parent's
    id, None for the root), or None if it is one. ``where`` names the formation or the running swarm, ``robot``
    what an id must be (a robot of the formation, a live robot of a swarm)."""
    pair = split_link(link)
    if pair is None:
        return None
    parent, child = pair
    for rid in (child, parent):
        if rid not in parents:
            return f'"{link}": "{rid}" is not {robot}'
    actual = parents[child]
    if actual == parent:
        return None
    why = f"{child} is the root" if actual is None else f"{child}'s parent is {actual}"
    if parents[parent] == child:  # given the wrong way round
        why += f"; did you mean {child}->{parent}?"
    return f'"{link}" is not a link of {where} ({why})'


def fault_option(text: str, tree: Tree) -> FaultSpec:
    """A ``--fault LINK:ITEMS`` of the command line, its link checked against the formation as a [[fault]]
    table's is; raises FaultError with one line naming the option's text."""
    spec = parse_fault(text)
    problem = link_problem(spec.link, tree)
    if problem is not None:
        raise FaultError(f'fault "{text}": {problem}')
    return spec


def robot_fault_problem(spec: FaultSpec, tree: Tree, robot_id: str) -> str | None:
    """Why robot ``robot_id`` cannot apply a fault of its command line, or None: a robot shapes only its own
    parent link (its children shape theirs), so a fault on another link would change nothing, silently."""
    i = tree.ids.index(robot_id)
    p = int(tree.parent[i])
    if p < 0:
        return f"robot {robot_id} is the root: it has no parent link to fault"
    if spec.link == "*":
        return None
    own = link_name(tree.ids[p], robot_id)
    if spec.link != own:
        return f"robot {robot_id} faults its own parent link only, {own}"
    return None


def _faults(raw: Any, tree: Tree) -> tuple[FaultSpec, ...]:
    """The [[fault]] tables; each link must be "*" or a parent->child link of the tree."""
    if not isinstance(raw, list) or not raw:
        raise _fail("fault", f"expected one or more [[fault]] tables, got {_show(raw)}")
    faults = []
    for i, t in enumerate(raw):
        key = f"fault[{i}]"
        try:
            spec = fault_from_table(_table(t, key), key)
        except FaultError as exc:
            raise ScenarioError(str(exc)) from None
        problem = link_problem(spec.link, tree)
        if problem is not None:
            raise _fail(f"{key}.link", problem)
        faults.append(spec)
    return tuple(faults)


def _assemble(base: dict[str, Any], robots: list[RobotSpec], reference: Reference, source: str) -> Scenario:
    try:
        tree = build_tree([r.id for r in robots], [r.parent for r in robots], [r.delay for r in robots])
    except TreeError as exc:
        where = f"robot[{exc.index}].{exc.field}" if exc.index is not None else "robot"
        raise _fail(where, str(exc)) from None
    warnings = tuple(
        f"robots {a} and {b} have the same total delay behind the root: they converge onto the same point"
        for a, b in tree.equal_total_delays()
    )
    return Scenario(reference=reference, robots=tuple(robots), tree=tree, source=source, warnings=warnings, **base)


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a decoded TOML document into a Scenario; raises ScenarioError naming the key at fault."""
    _no_unknown(data, _TOP, "")
    dt = _number(data.get("dt", 0.01), "dt", lo=0.0, lo_open=True, hi=1.0)
    base: dict[str, Any] = {
        "name": _str(data.get("name", Path(source).stem), "name"),
        "duration": _duration(data.get("duration", 60.0), "duration", dt),
        "dt": dt,
        "delay": _number(data.get("delay", 3.0), "delay", lo=dt),
        "alpha": _number(data.get("alpha", 0.8), "alpha", lo=0.0, hi=1.0, lo_open=True),
        "kappa": _number(data.get("kappa", 5.0), "kappa", lo=0.0, lo_open=True),
        "delta": _number(data.get("delta", 0.1), "delta", lo=0.0, lo_open=True),
    }
    name_problem = key_chunk_problem(base["name"])
    if name_problem is not None:
        # Without a name key the file's name is the scenario's: say so, or the key at fault is nowhere in the file.
        where = "" if "name" in data else " (from the file's name: give the scenario a name = \"...\" key)"
        raise _fail("name", name_problem + where)
    if "reference" not in data:
        raise _fail("reference", "missing: the root needs a reference path ([reference] with a type)")
    reference = _reference(data["reference"])
    if ("robot" in data) == ("formation" in data):
        raise _fail("robot", "give either [[robot]] entries or one [formation] table, not both or neither")
    settings = FormationSettings()
    if "robot" in data:
        raw_robots = data["robot"]
        if not isinstance(raw_robots, list) or not raw_robots:
            raise _fail("robot", "expected one or more [[robot]] tables")
        robots = [_robot(r, i, base) for i, r in enumerate(raw_robots)]
        problem = step_problem(robots, dt)
        if problem is not None:
            i, key, why = problem
            raise _fail(f"robot[{i}].{key}", why)
    else:
        robots, settings = _formation(data["formation"], reference, base)
        problem = step_problem(robots, dt)
        if problem is not None:
            raise _fail(f"formation.{problem[1]}", problem[2])
    sc = replace(_assemble(base, robots, reference, source), formation=settings)
    if "fault" in data:
        sc = replace(sc, faults=_faults(data["fault"], sc.tree))
    return replace(sc, policy=_policy(data))


def _policy(data: dict[str, Any]) -> FailurePolicy:
    restart = data.get("restart", False)
    if not isinstance(restart, bool):
        raise _fail("restart", f"expected true or false, got {_show(restart)}")
    return FailurePolicy(
        stale_timeout=_number(data.get("stale_timeout", 0.5), "stale_timeout", lo=0.0, lo_open=True),
        brake_time=_number(data.get("brake_time", 1.0), "brake_time", lo=0.0, lo_open=True),
        on_parent_loss=_str(data.get("on_parent_loss", "stop"), "on_parent_loss", PARENT_LOSS_POLICIES),
        restart=restart,
    )


def builtin_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("swarm.scenarios").iterdir() if p.name.endswith(".toml"))


def load_scenario(spec: str | Path) -> Scenario:
    """Load a scenario from a TOML path or a built-in name (``paper``); errors are prefixed with the file."""
    path = Path(spec)
    if path.suffix != ".toml" and not path.is_file() and str(spec) in builtin_names():  # a folder "paper" is none
        text = resources.files("swarm.scenarios").joinpath(f"{spec}.toml").read_text()
        source = f"{spec} (built-in)"
    else:
        try:
            raw = path.read_bytes()
            # Many Windows editors save UTF-8 with a byte-order mark, which TOML does not allow but which says
            # nothing but "UTF-8": it goes, and a line 1 error's column stays the one the editor shows.
            bom = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
            text = raw[bom:].decode("utf-8")  # TOML is UTF-8, whatever the locale
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"{spec}: not valid TOML (not UTF-8 text at byte {bom + exc.start})") from None
        except FileNotFoundError:
            raise ScenarioError(
                f"{spec}: no such file, and not a built-in scenario ({', '.join(builtin_names())})"
            ) from None
        except IsADirectoryError:  # (swarm report's FOLDER given first, without the SCENARIO before it)
            raise ScenarioError(f"{spec}: a folder, not a scenario: SCENARIO is a TOML file or a built-in name "
                                f"({', '.join(builtin_names())})") from None
        except OSError as exc:
            raise ScenarioError(f"{spec}: cannot read ({exc.strerror})") from None
        source = str(spec)
        # Line ends as a file read as text has them (a file saved with old Mac CR line ends loads, as it did).
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML ({exc})") from None
    try:
        return parse_scenario(data, source=Path(str(spec)).name)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def reference_stops(reference: Reference, duration: float, dt: float, samples: int = 10_001,
                    most: int = 200_001) -> str | None:
    """A warning if the reference's speed nu_r (5) falls to about 0 within the run (or its first period): the
    law's convergence (Theorem 1) needs a moving reference, and where it stands its heading is undefined.
    Sampled at least once a tick, the robots' view of it, in ``samples`` to ``most`` points."""
    span = min(duration, reference.period or duration)
    t = np.linspace(0.0, span, min(max(samples, int(span / dt) + 1), most))
    nu = reference_state(reference, t).nu
    i = int(np.argmin(nu))
    if nu[i] > 1e-3 * max(float(nu.max()), 1e-12):
        return None
    return (f"reference: its speed falls to {nu[i]:.2g} m/s at t = {t[i]:.2f} s: the tracking law needs a moving "
            "reference (Theorem 1), and the robots may stand or hold where it stops")


def observer_step_problem(robots: Sequence[RobotSpec], dt: float) -> tuple[int, str] | None:
    """The first robot whose observer diverges at this tick (``correction_step_growth`` >= 1), and why."""
    for i, r in enumerate(robots):
        o = r.observer
        if o is None:
            continue
        growth = correction_step_growth(o.type, o.lambda1, o.lambda2, dt)
        if growth >= 1.0 and dt * max(*o.lambda1, *o.lambda2) < 1e-12:
            # 1 - dt lambda rounds to 1: the error would never shrink, in floating point
            return i, (f"dt = {dt:g} s is too short for robot {r.id}'s {o.type} observer (lambda1 "
                       f"{_gains_text(o.lambda1)}, lambda2 {_gains_text(o.lambda2)}): a tick's correction is below "
                       "a float's precision, so its error would never shrink; lengthen dt")
        if growth >= 1.0:
            return i, (f"dt = {dt:g} s is too long for robot {r.id}'s {o.type} observer (lambda1 "
                       f"{_gains_text(o.lambda1)}, lambda2 {_gains_text(o.lambda2)}): each tick would multiply its "
                       f"error by up to {growth:.2f}; shorten dt or lower the gains")
    return None


def law_step_problem(robots: Sequence[RobotSpec], dt: float) -> tuple[int, str] | None:
    """The first robot whose tracking law overshoots its own error in one tick (k1 dt or k3 dt >= 2), and why.

    Held over a tick, the law moves xi1 by dt k1 phi(xi1) and xi3 by dt k3 phi(xi3), eq. (10)-(12) (the other
    terms aside): x -> x - c phi(x), c = k dt, which for alpha < 1 settles on a swing of amplitude
    (c / 2)^(1 / (1 - alpha)) about zero and for alpha = 1 diverges once c > 2; from c = 2 on that is 1 m (or
    1 rad) or more whatever alpha: a run of numbers without meaning (the continuous law converges for any gains)."""
    for i, r in enumerate(robots):
        for name, k in (("k1", r.gains[0]), ("k3", r.gains[2])):
            if k * dt >= 2.0:
                return i, (f"dt = {dt:g} s is too long for robot {r.id}'s {name} = {k:g}: each tick of the law would "
                           f"overshoot its error (k dt = {k * dt:g}, at least 2: a swing of 1 m or 1 rad or more, or "
                           "divergence); shorten dt or lower the gains")
    return None


def step_problem(robots: Sequence[RobotSpec], dt: float) -> tuple[int, str, str] | None:
    """The first robot whose observer or law the tick is too long for (or too short, for an observer): its index,
    the key at fault ("observer" or "gains") and why."""
    for check, key in ((observer_step_problem, "observer"), (law_step_problem, "gains")):
        problem = check(robots, dt)
        if problem is not None:
            return problem[0], key, problem[1]
    return None


def _gains_text(v: tuple[float, float, float]) -> str:
    return f"{v[0]:g}" if v[0] == v[1] == v[2] else "[" + ", ".join(f"{x:g}" for x in v) + "]"


def formation_fingerprint(sc: Scenario) -> str:
    """A short hash of what every process of one swarm must share beside its dt and duration: the robots, their
    parents and delays, and the reference path, as the user gave them.  The clock carries the launcher's, so that a
    robot started with another file, or other --robots, is refused instead of running a formation of its own."""
    text = repr((sc.name, sc.tree.ids, tuple(r.parent for r in sc.robots), tuple(r.delay for r in sc.robots),
                 sc.reference))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def with_generated_formation(sc: Scenario, topology: str, n: int, branching: int = 2) -> Scenario:
    """The same scenario with its robots replaced by a generated formation (``--robots N --topology``)."""
    if topology not in TOPOLOGIES:
        raise ScenarioError(f'--topology: "{topology}" is not one of {", ".join(TOPOLOGIES)}')
    if n < 1:
        raise ScenarioError(f"--robots: must be >= 1, got {n}")
    if branching < 1:
        raise ScenarioError(f"--branching: must be >= 1, got {branching}")
    base = {k: getattr(sc, k) for k in ("name", "duration", "dt", "delay", "alpha", "kappa", "delta")}
    robots = _generated(sc.reference, topology, n, branching, base, sc.formation)
    problem = _generated_pose_problem(robots)
    if problem is not None:
        raise ScenarioError(f"--robots: {problem}")
    # Only the "*" faults survive: the generated robots are not the file's.
    faults = tuple(f for f in sc.faults if f.link == "*")
    return replace(_assemble(base, robots, sc.reference, sc.source), faults=faults, policy=sc.policy,
                   formation=sc.formation)


def with_overrides(sc: Scenario, **changes: Any) -> Scenario:
    """A copy with top-level values changed (``duration``, ``dt``) after the same range checks."""
    if "dt" in changes:
        dt = _number(changes["dt"], "--dt", lo=0.0, lo_open=True, hi=1.0)
        # A delay shorter than one tick is refused in the file (delay >= dt); so it is here.
        for r in sc.robots:
            if r.parent is not None and r.delay < dt:
                raise ScenarioError(f"--dt: {dt:g} s is longer than robot {r.id}'s delay of {r.delay:g} s "
                                    "(a delay is at least one tick)")
        problem = step_problem(sc.robots, dt)
        if problem is not None:
            raise ScenarioError(f"--dt: {problem[2]}")
    if "duration" in changes:
        _duration(changes["duration"], "--duration", changes.get("dt", sc.dt))
    return replace(sc, **changes)
