"""The scenario loader (swarm/scenario.py): every key into its field, and one test per kind of mistake.

Every mistake must raise ScenarioError with a one-line message ``<file>: <key>: <what is wrong>``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from launch.sim_cmd import formation_warnings
from swarm.faults import FaultError
from swarm.formation import generated_parents
from swarm.observer import DEFAULT_GAINS
from swarm.reference import Circle, Lissajous, Waypoints, reference_state
from swarm.scenario import (
    DEFAULT_GAINS_K,
    NoiseSpec,
    ObserverSpec,
    ScenarioError,
    builtin_names,
    fault_option,
    load_scenario,
    parents_link_problem,
    with_generated_formation,
    with_overrides,
)

ROBOTS = [
    'id = "m"\npose = [0, 0, 0]',
    'id = "s1"\nparent = "m"\npose = [-1, 0, 0]',
    'id = "s2"\nparent = "s1"\npose = [-2, 0, 0]',
]


def doc(top: str = "", ref: str = 'type = "circle"', robots: list[str] | None = None, extra: str = "") -> str:
    """A scenario's TOML text: top-level keys, a [reference] table, [[robot]] tables, then any other tables."""
    parts = [top, "[reference]", ref]
    for r in ROBOTS if robots is None else robots:
        parts += ["[[robot]]", r]
    parts.append(extra)
    return "\n".join(parts) + "\n"


def with_robot(i: int, lines: str) -> list[str]:
    """The default three robots with extra lines in robot i."""
    out = list(ROBOTS)
    out[i] = out[i] + "\n" + lines
    return out


def load_text(tmp_path: Path, text: str, name: str = "sc.toml"):  # type: ignore[no-untyped-def]
    p = tmp_path / name
    p.write_text(text)
    return load_scenario(p)


def error_of(tmp_path: Path, text: str | bytes, name: str = "bad.toml") -> str:
    """Load a faulty scenario; check the message is one line prefixed by the file; return the rest."""
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert "\n" not in msg and "\r" not in msg, msg
    assert msg.startswith(f"{p}: "), msg
    return msg[len(f"{p}: ") :]


def assert_names_key(msg: str, key: str) -> None:
    assert msg.startswith(f"{key}: "), f"{msg!r} does not start with {key!r}"


# --- every key into its field --------------------------------------------------------------------------

FULL = """
name = "full"
duration = 12.5
dt = 0.02
delay = 2.5
alpha = 0.7
kappa = 4.0
delta = 0.15

[reference]
type = "lissajous"
amplitude = [1.5, 0.5]
frequency = [0.3, 0.15]
phase = [0.1, -0.2]
center = [2.0, -1.0]

[[robot]]
id = "lead"
pose = [0.1, 0.2, 0.3]
gains = [1.1, 1.2, 1.3]
kappa = 6.0
alpha = 0.9
limits = { v = 1.5, omega = 2.5 }
noise = { position = 0.01, heading = 0.02, seed = 42 }

[[robot]]
id = "f1"
parent = "lead"
pose = [-1.0, 0.0, 0.0]
delay = 1.5
observer = { type = "position", lambda1 = [3.0, 4.0, 5.0], lambda2 = 7.0, initial_error = [0.1, 0.2, 0.3] }

[[robot]]
id = "f2"
parent = "f1"
pose = [-2, 0, 1]
observer = { lambda1 = 3, lambda2 = [1, 2, 3] }
noise = { position = 0.05 }
limits = { v = 0.5 }
"""


def test_every_top_level_and_robot_key(tmp_path: Path) -> None:
    sc = load_text(tmp_path, FULL, "full.toml")
    assert (sc.name, sc.duration, sc.dt, sc.delay, sc.alpha, sc.kappa, sc.delta) == (
        "full",
        12.5,
        0.02,
        2.5,
        0.7,
        4.0,
        0.15,
    )
    assert sc.ticks == 625
    assert sc.source == "full.toml"
    assert sc.warnings == ()
    assert sc.reference == Lissajous(amplitude=(1.5, 0.5), frequency=(0.3, 0.15), phase=(0.1, -0.2), center=(2.0, -1.0))

    lead, f1, f2 = sc.robots
    assert lead.id == "lead" and lead.parent is None
    assert lead.pose == (0.1, 0.2, 0.3)
    assert lead.gains == (1.1, 1.2, 1.3)
    assert (lead.kappa, lead.alpha, lead.delay) == (6.0, 0.9, 0.0)
    assert lead.observer is None
    assert (lead.v_max, lead.omega_max) == (1.5, 2.5)
    assert lead.noise == NoiseSpec(position=0.01, heading=0.02, seed=42)

    assert f1.parent == "lead" and f1.pose == (-1.0, 0.0, 0.0)
    assert f1.gains == DEFAULT_GAINS_K
    assert (f1.kappa, f1.alpha, f1.delay) == (4.0, 0.7, 1.5)  # kappa, alpha from the top level
    assert f1.observer == ObserverSpec(
        type="position", lambda1=(3.0, 4.0, 5.0), lambda2=(7.0, 7.0, 7.0), initial_error=(0.1, 0.2, 0.3)
    )
    assert (f1.v_max, f1.omega_max) == (math.inf, math.inf)
    assert f1.noise is None

    assert f2.pose == (-2.0, 0.0, 1.0) and all(isinstance(v, float) for v in f2.pose)  # integers are numbers
    assert f2.delay == 2.5  # the top-level delay
    assert f2.observer == ObserverSpec(type="paper", lambda1=(3.0, 3.0, 3.0), lambda2=(1.0, 2.0, 3.0))
    assert f2.noise == NoiseSpec(position=0.05, heading=0.0, seed=2)  # seed defaults to the robot's index
    assert (f2.v_max, f2.omega_max) == (0.5, math.inf)

    assert sc.tree.ids == ("lead", "f1", "f2")
    assert list(sc.tree.parent) == [-1, 0, 1]
    np.testing.assert_array_equal(sc.tree.delay, [0.0, 1.5, 2.5])
    assert sc.robot("f1") is f1


def test_defaults(tmp_path: Path) -> None:
    sc = load_text(tmp_path, doc(), "minimal.toml")
    assert sc.name == "minimal"  # the file's stem
    assert (sc.duration, sc.dt, sc.delay, sc.alpha, sc.kappa, sc.delta) == (60.0, 0.01, 3.0, 0.8, 5.0, 0.1)
    assert sc.reference == Circle()
    m, s1, _ = sc.robots
    assert m.gains == DEFAULT_GAINS_K == (1.5, 2.0, 0.5)
    assert (m.kappa, m.alpha, m.delay, m.observer, m.noise) == (5.0, 0.8, 0.0, None, None)
    assert (m.v_max, m.omega_max) == (math.inf, math.inf)
    assert s1.delay == 3.0
    assert s1.observer == ObserverSpec(type="paper", lambda1=(2.0, 2.0, 2.0), lambda2=(1.0, 1.0, 1.0))
    assert s1.observer == ObserverSpec()
    pos = load_text(tmp_path, doc(robots=with_robot(1, 'observer = { type = "position" }')))
    l1, l2 = DEFAULT_GAINS["position"]
    assert pos.robots[1].observer == ObserverSpec(type="position", lambda1=(l1,) * 3, lambda2=(l2,) * 3)
    noisy = load_text(tmp_path, doc(robots=with_robot(2, "noise = {}")))
    assert noisy.robots[2].noise == NoiseSpec(position=0.0, heading=0.0, seed=2)


def test_reference_lissajous_defaults(tmp_path: Path) -> None:
    sc = load_text(tmp_path, doc(ref='type = "lissajous"'))
    assert sc.reference == Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1), phase=(0.0, 0.0), center=(0.0, 0.0))


def test_reference_circle_keys(tmp_path: Path) -> None:
    ref = 'type = "circle"\ncenter = [1.0, -2.0]\nradius = 2.5\nomega = -0.3\nphase = 0.7'
    sc = load_text(tmp_path, doc(ref=ref))
    assert sc.reference == Circle(center=(1.0, -2.0), radius=2.5, omega=-0.3, phase=0.7)
    assert load_text(tmp_path, doc()).reference == Circle(center=(0.0, 0.0), radius=1.0, omega=0.2, phase=0.0)


def test_reference_waypoints_keys(tmp_path: Path) -> None:
    ref = 'type = "waypoints"\npoints = [[0, 0], [2, 0], [2, 1.5], [0.5, 2]]\nperiod = 45.0'
    sc = load_text(tmp_path, doc(ref=ref))
    assert isinstance(sc.reference, Waypoints)
    assert sc.reference.points == ((0.0, 0.0), (2.0, 0.0), (2.0, 1.5), (0.5, 2.0))
    assert sc.reference.period == 45.0
    dflt = load_text(tmp_path, doc(ref='type = "waypoints"\npoints = [[0, 0], [1, 0], [0, 1]]'))
    assert dflt.reference.period == 60.0


def test_formation_keys(tmp_path: Path) -> None:
    top = "delay = 2.0\nkappa = 7.0\nalpha = 0.6"
    extra = """[formation]
topology = "tree"
robots = 7
branching = 3
gains = [1.0, 2.0, 3.0]
spacing = 0.5
observer = { type = "position", lambda1 = 5.0, initial_error = [0.1, 0, 0] }
"""
    sc = load_text(tmp_path, doc(top=top, robots=[], extra=extra))
    assert len(sc.robots) == 7
    assert sc.tree.ids == ("m", "s1", "s2", "s3", "s4", "s5", "s6")
    assert list(sc.tree.parent) == generated_parents("tree", 7, branching=3) == [-1, 0, 0, 0, 1, 1, 1]
    np.testing.assert_allclose(sc.tree.total_delay(), 2.0 * np.arange(7))
    want_obs = ObserverSpec(type="position", lambda1=(5.0,) * 3, lambda2=(50.0,) * 3, initial_error=(0.1, 0.0, 0.0))
    for r in sc.robots:
        assert r.gains == (1.0, 2.0, 3.0) and (r.kappa, r.alpha) == (7.0, 0.6)
        assert r.observer == (None if r.parent is None else want_obs)
    # Lined up behind the path's start, staggered, no two closer than the spacing.
    start = reference_state(sc.reference, 0.0).q
    th = float(start[2])
    back, side = np.array([-math.cos(th), -math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    p0 = start[:2] + back * 0.5 - side * 0.25
    np.testing.assert_allclose(sc.robots[0].pose, [p0[0], p0[1], th], atol=1e-12)
    xy = np.array([r.pose[:2] for r in sc.robots])
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 0.5 - 1e-12


def test_formation_defaults(tmp_path: Path) -> None:
    sc = load_text(tmp_path, doc(top="delta = 0.2", robots=[], extra='[formation]\ntopology = "star"\nrobots = 4'))
    assert list(sc.tree.parent) == [-1, 0, 0, 0]
    assert all(r.gains == DEFAULT_GAINS_K for r in sc.robots)
    assert all(r.observer == ObserverSpec() for r in sc.robots[1:])
    # spacing defaults to 3 delta: neighbours are spacing * sqrt(2) apart (one back, one across).
    xy = np.array([r.pose[:2] for r in sc.robots])
    np.testing.assert_allclose(np.linalg.norm(np.diff(xy, axis=0), axis=1), 0.6 * math.sqrt(2))
    assert sc.warnings == ()  # generated formations have distinct total delays
    chain = load_text(tmp_path, doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 1'))
    assert chain.tree.ids == ("m",)
    tree = load_text(tmp_path, doc(robots=[], extra='[formation]\ntopology = "tree"\nrobots = 5'))
    assert list(tree.tree.parent) == [-1, 0, 0, 1, 1]  # branching 2


def test_the_builtin_paper_scenario_loads() -> None:
    assert "paper" in builtin_names()
    sc = load_scenario("paper")
    assert sc.name == "paper" and sc.source == "paper"
    assert sc.reference == Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1))
    assert sc.tree.ids == ("m", "s1", "s2") and list(sc.tree.parent) == [-1, 0, 1]
    assert [r.gains for r in sc.robots] == [(1.7, 1.7, 1.2), (1.5, 2.0, 0.35), (1.5, 1.5, 0.25)]  # Table 1
    obs = [r.observer for r in sc.robots]
    assert obs[0] is None
    assert obs[1] is not None and (obs[1].lambda1, obs[1].lambda2) == ((2.0,) * 3, (1.0,) * 3)
    assert obs[2] is not None and (obs[2].lambda1, obs[2].lambda2) == ((4.0,) * 3, (2.0,) * 3)
    assert sc.delay == 3.0 and [r.delay for r in sc.robots] == [0.0, 3.0, 3.0]
    assert sc.warnings == ()


def test_equal_total_delays_are_warned_about(tmp_path: Path) -> None:
    robots = [ROBOTS[0], ROBOTS[1], 'id = "s2"\nparent = "m"\npose = [-2, 0, 0]']
    sc = load_text(tmp_path, doc(robots=robots))
    assert len(sc.warnings) == 1
    assert "s1" in sc.warnings[0] and "s2" in sc.warnings[0] and "same total delay" in sc.warnings[0]
    robots[2] += "\ndelay = 6.0"
    assert load_text(tmp_path, doc(robots=robots)).warnings == ()


def test_overrides_and_generated_formation() -> None:
    sc = load_scenario("paper")
    short = with_overrides(sc, duration=5.0, dt=0.02)
    assert (short.duration, short.dt, short.ticks) == (5.0, 0.02, 250)
    with pytest.raises(ScenarioError, match=r"^--dt: "):
        with_overrides(sc, dt=0.0)
    with pytest.raises(ScenarioError, match=r"^--duration: "):
        with_overrides(sc, duration=0.001)
    with pytest.raises(ScenarioError, match=r"^--duration: at most 1e\+06 s \(11\.6 days\)"):
        with_overrides(sc, duration=2e6)  # past the times the messages carry: the swarm would reject its own
    assert with_overrides(sc, duration=1e6).duration == 1e6
    big = with_generated_formation(sc, "star", 5)
    assert len(big.robots) == 5 and big.reference == sc.reference and big.warnings == ()
    with pytest.raises(ScenarioError, match=r"^--topology: "):
        with_generated_formation(sc, "ring", 5)
    with pytest.raises(ScenarioError, match=r"^--robots: "):
        with_generated_formation(sc, "chain", 0)
    with pytest.raises(ScenarioError, match=r"^--branching: must be >= 1, got 0$"):
        with_generated_formation(sc, "tree", 5, branching=0)


@pytest.mark.parametrize(
    ("ref", "stops"),
    [
        ('type = "circle"\nomega = 0.0', True),
        ('type = "waypoints"\npoints = [[0, 0], [1, 0], [2, 0]]', True),  # there and back: it turns on the spot
        ('type = "waypoints"\npoints = [[0, 0], [1, 0], [1, 1], [0, 1]]', False),
        ('type = "lissajous"', False),
    ],
)
def test_a_reference_that_stops_is_warned_about(tmp_path: Path, ref: str, stops: bool) -> None:
    warnings = formation_warnings(load_text(tmp_path, doc(ref=ref)))
    slow = [w for w in warnings if w.startswith("reference: its speed falls to")]
    assert bool(slow) is stops, warnings
    if stops:
        assert "the tracking law needs a moving reference (Theorem 1)" in slow[0]


def test_a_reference_is_warned_about_only_if_it_stops_within_the_run_as_given(tmp_path: Path) -> None:
    """x = sin(0.2 t) alone stands at t = 2.5 pi = 7.85 s: a run cut to 5 s by --duration never gets there."""
    sc = load_text(tmp_path, doc(top="duration = 20.0", ref='type = "lissajous"\namplitude = [1.0, 0.0]'))
    slow = [w for w in formation_warnings(sc) if w.startswith("reference: its speed falls to")]
    assert len(slow) == 1 and " at t = 7.85 s: " in slow[0], slow
    assert not any(w.startswith("reference:") for w in formation_warnings(with_overrides(sc, duration=5.0)))


def test_a_closing_point_is_named_as_such(tmp_path: Path) -> None:
    msg = error_of(tmp_path, doc(ref='type = "waypoints"\npoints = [[0, 0], [1, 0], [1, 1], [0, 0]]'))
    assert msg == "reference.points: the last point repeats the first: the path is closed already, leave it out"


def test_a_tick_too_long_for_an_observer_is_refused(tmp_path: Path) -> None:
    """The observers' correction is an Euler step of one tick: at dt = 0.6 s s2's (4I, 2I) would diverge."""
    sc = load_scenario("paper")
    assert with_overrides(sc, dt=0.5).dt == 0.5
    with pytest.raises(ScenarioError, match=r"^--dt: dt = 0\.6 s is too long for robot s2's paper observer "
                                            r"\(lambda1 4, lambda2 2\): each tick would multiply its error by up "
                                            r"to 1\.05; shorten dt or lower the gains$"):
        with_overrides(sc, dt=0.6)
    msg = error_of(tmp_path, doc("dt = 0.3", robots=with_robot(1, 'observer = { type = "position" }')))
    assert_names_key(msg, "robot[1].observer")
    assert "dt = 0.3 s is too long for robot s1's position observer (lambda1 10, lambda2 50)" in msg


def test_gains_whose_law_overshoots_in_one_tick_are_refused(tmp_path: Path) -> None:
    """k1 = 400 at dt = 0.01 s: x -> x - 4 phi(x) swings by (4/2)^(1/(1-alpha)) = 32 m at alpha = 0.8, and a run
    went to 5e7 m with no word; a lockstep launch of it hung, its children refusing poses beyond the wire's
    bounds.  k dt = 2 on is refused for k1 and k3, in the file and by --dt."""
    msg = error_of(tmp_path, doc(robots=with_robot(0, "gains = [400.0, 400.0, 400.0]")))
    assert_names_key(msg, "robot[0].gains")
    assert ("dt = 0.01 s is too long for robot m's k1 = 400: each tick of the law would overshoot its error "
            "(k dt = 4, at least 2: a swing of 1 m or 1 rad or more, or divergence); shorten dt or lower the gains"
            ) in msg, msg
    assert "robot s1's k3 = 200: " in error_of(tmp_path, doc(robots=with_robot(1, "gains = [1.0, 1.0, 200.0]")))
    sc = load_text(tmp_path, doc(robots=with_robot(1, "gains = [199.0, 2.0, 199.0]")))
    assert sc.robot("s1").gains == (199.0, 2.0, 199.0)
    with pytest.raises(ScenarioError, match=r"^--dt: dt = 0\.02 s is too long for robot s1's k1 = 199: "):
        with_overrides(sc, dt=0.02)


def test_a_longer_tick_must_not_exceed_any_delay() -> None:
    """The file refuses a delay shorter than its tick; --dt must not let one through."""
    sc = load_scenario("paper")
    assert with_overrides(sc, dt=0.5).dt == 0.5
    with pytest.raises(ScenarioError, match=r"^--dt: 0\.9 s is longer than robot \w+'s delay of 0\.8 s"):
        with_overrides(replace(sc, robots=tuple(replace(r, delay=0.8) if r.parent else r for r in sc.robots)),
                       dt=0.9)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("s1->m:drop=0.5", '"s1->m" is not a link of the formation (m is the root; did you mean m->s1?)'),
        ("m->s9:drop=0.5", '"m->s9": "s9" is not a robot'),
        ("m->s2:drop=0.5", '"m->s2" is not a link of the formation (s2\'s parent is s1)'),
        ("m->s1:drop=5", '"drop=5": must be between 0 and 1, got 5.0'),
    ],
)
def test_a_fault_option_is_checked_against_the_formation(text: str, why: str) -> None:
    tree = load_scenario("paper").tree
    with pytest.raises(FaultError) as exc:
        fault_option(text, tree)
    assert str(exc.value) == f'fault "{text}": {why}'
    assert fault_option("m->s1:drop=0.5", tree).drop == 0.5
    assert fault_option("*:delay=0.1", tree).link == "*"


def test_a_link_is_checked_against_the_parents_a_running_swarm_reports() -> None:
    # s2 has re-attached to m after s1's death; s3 still names its dead parent s1, which is no live robot.
    parents = {"m": None, "s2": "m", "s3": "s1"}
    where = {"where": 'the running swarm "paper"', "robot": 'a live robot of swarm "paper"'}
    assert parents_link_problem("m->s2", parents, **where) is None
    assert parents_link_problem("*", {}, **where) is None
    assert parents_link_problem("s1->s2", parents, **where) == '"s1->s2": "s1" is not a live robot of swarm "paper"'
    assert parents_link_problem("s2->m", parents, **where) == (
        '"s2->m" is not a link of the running swarm "paper" (m is the root; did you mean m->s2?)')
    assert parents_link_problem("m->s3", parents, **where) == (
        '"m->s3" is not a link of the running swarm "paper" (s3\'s parent is s1)')
    assert parents_link_problem("s3->s2", {"m": None, "s2": "m", "s3": "s2"}) == (
        '"s3->s2" is not a link of the formation (s2\'s parent is m; did you mean s2->s3?)')


# --- one test per kind of mistake ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (doc(top='duration = "long"'), "duration"),
        (doc(top="dt = [0.01]"), "dt"),
        (doc(top="name = 3"), "name"),
        (doc(top="alpha = true"), "alpha"),
        ("reference = 3\n" + doc().replace('[reference]\ntype = "circle"', ""), "reference"),
        (doc(ref='type = "circle"\nradius = "big"'), "reference.radius"),
        (doc(ref='type = "circle"\ncenter = 1.0'), "reference.center"),
        (doc(ref='type = "waypoints"\npoints = [[0, 0], [1, 0], [1, "x"]]'), "reference.points[2][1]"),
        (doc(robots=['id = "m"\npose = "here"']), "robot[0].pose"),
        (doc(robots=['id = "m"\npose = [0, 0, "north"]']), "robot[0].pose[2]"),
        (doc(robots=with_robot(1, "gains = 1.5")), "robot[1].gains"),
        (doc(robots=[ROBOTS[0], 'id = "s1"\nparent = 3\npose = [0, 0, 0]']), "robot[1].parent"),
        (doc(robots=["id = 7\npose = [0, 0, 0]"]), "robot[0].id"),
        (doc(robots=with_robot(1, 'observer = "paper"')), "robot[1].observer"),
        (doc(robots=with_robot(1, 'observer = { lambda1 = "big" }')), "robot[1].observer.lambda1"),
        (doc(robots=with_robot(0, "limits = 3")), "robot[0].limits"),
        (doc(robots=with_robot(0, "noise = { seed = 1.5 }")), "robot[0].noise.seed"),
        (doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 2.5'), "formation.robots"),
        ("robot = 1\n" + doc(robots=[]), "robot"),
    ],
)
def test_wrong_type(tmp_path: Path, text: str, key: str) -> None:
    msg = error_of(tmp_path, text)
    assert_names_key(msg, key)
    assert "expected" in msg


@pytest.mark.parametrize(
    ("text", "key", "why"),
    [
        (doc(top="alpha = 0"), "alpha", "must be > 0"),
        (doc(top="alpha = 1.5"), "alpha", "must be <= 1"),
        (doc(top="dt = 0"), "dt", "must be > 0"),
        (doc(top="dt = 2.0"), "dt", "must be <= 1"),
        (doc(top="dt = 0.1\nduration = 0.05"), "duration", "must be >= 0.1"),
        (doc(top="duration = inf"), "duration", "must be finite"),
        (doc(top="duration = 2e6"), "duration", "at most 1e+06 s (11.6 days)"),
        (doc(top="delay = 0.001"), "delay", "must be >= 0.01"),
        (doc(top="kappa = -1"), "kappa", "must be > 0"),
        (doc(top="delta = 0"), "delta", "must be > 0"),
        (doc(ref='type = "circle"\nradius = 0'), "reference.radius", "must be > 0"),
        (doc(ref='type = "lissajous"\nfrequency = [-0.2, 0.1]'), "reference.frequency[0]", "must be >= 0"),
        (doc(ref='type = "waypoints"\npoints = [[0, 0], [1, 0], [0, 1]]\nperiod = 0'), "reference.period", "> 0"),
        (doc(ref='type = "waypoints"\npoints = [[0, 0], [1, 0]]'), "reference.points", "at least 3"),
        (doc(ref='type = "waypoints"\npoints = [[0, 0], [1, 0], [1, 0]]'), "reference.points", "coincide"),
        (doc(robots=with_robot(0, "gains = [1.0, 0.0, 1.0]")), "robot[0].gains[1]", "must be > 0"),
        (doc(robots=with_robot(0, "alpha = 1.2")), "robot[0].alpha", "must be <= 1"),
        (doc(robots=with_robot(0, "kappa = 0")), "robot[0].kappa", "must be > 0"),
        (doc(robots=with_robot(1, "delay = 0")), "robot[1].delay", "must be >= 0.01"),
        (doc(robots=with_robot(1, "observer = { lambda1 = 0 }")), "robot[1].observer.lambda1", "must be > 0"),
        (doc(robots=with_robot(1, "observer = { lambda2 = [1, -1, 1] }")), "robot[1].observer.lambda2[1]", "> 0"),
        (doc(robots=with_robot(1, "observer = { initial_error = [0, 0] }")), "robot[1].observer.initial_error", "3"),
        (doc(robots=with_robot(0, "limits = { v = 0 }")), "robot[0].limits.v", "must be > 0"),
        (doc(robots=with_robot(0, "limits = { omega = -1 }")), "robot[0].limits.omega", "must be > 0"),
        (doc(robots=with_robot(0, "noise = { position = -0.1 }")), "robot[0].noise.position", "must be >= 0"),
        (doc(robots=with_robot(0, "noise = { heading = -0.1 }")), "robot[0].noise.heading", "must be >= 0"),
        (doc(robots=with_robot(0, "noise = { seed = -1 }")), "robot[0].noise.seed", "must be >= 0"),
        (doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 0'), "formation.robots", ">= 1"),
        (doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 1000001'), "formation.robots",
         "<= 1000000"),
        (doc(robots=[], extra='[formation]\ntopology = "tree"\nrobots = 3\nbranching = 0'), "formation.branching", ""),
        (doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 3\nspacing = 0'), "formation.spacing", "> 0"),
        (
            doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 3\ngains = [1, 1, 0]'),
            "formation.gains[2]",
            "",
        ),
    ],
)
def test_out_of_range(tmp_path: Path, text: str, key: str, why: str) -> None:
    msg = error_of(tmp_path, text)
    assert_names_key(msg, key)
    assert why in msg


@pytest.mark.parametrize(
    ("text", "key", "choices"),
    [
        (doc(ref='type = "spiral"'), "reference.type", "lissajous, circle, waypoints"),
        (doc(robots=with_robot(1, 'observer = { type = "kalman" }')), "robot[1].observer.type", "paper, position"),
        (doc(robots=[], extra='[formation]\ntopology = "ring"\nrobots = 3'), "formation.topology", "chain, tree, star"),
    ],
)
def test_not_one_of_the_choices(tmp_path: Path, text: str, key: str, choices: str) -> None:
    msg = error_of(tmp_path, text)
    assert_names_key(msg, key)
    assert choices in msg


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (doc(top="speed = 1.0"), "speed"),
        (doc(ref='type = "circle"\namplitude = [1, 1]'), "reference.amplitude"),  # a key of another type
        (doc(ref='type = "lissajous"\nradius = 1'), "reference.radius"),
        (doc(ref='type = "waypoints"\npoints = [[0, 0], [1, 0], [0, 1]]\nomega = 1'), "reference.omega"),
        (doc(robots=with_robot(0, "speed = 1")), "robot[0].speed"),
        (doc(robots=with_robot(1, "observer = { gain = 1 }")), "robot[1].observer.gain"),
        (doc(robots=with_robot(0, "limits = { a = 1 }")), "robot[0].limits.a"),
        (doc(robots=with_robot(0, "noise = { bias = 1 }")), "robot[0].noise.bias"),
        (doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 3\nsize = 2'), "formation.size"),
        (
            doc(robots=[], extra='[formation]\ntopology = "chain"\nrobots = 3\nobserver = { l1 = 2 }'),
            "formation.observer.l1",
        ),
    ],
)
def test_unknown_key(tmp_path: Path, text: str, key: str) -> None:
    msg = error_of(tmp_path, text)
    assert_names_key(msg, key)
    assert "unknown key (known: " in msg


def test_duplicate_id(tmp_path: Path) -> None:
    robots = [ROBOTS[0], ROBOTS[1], 'id = "s1"\nparent = "m"\npose = [-2, 0, 0]']
    msg = error_of(tmp_path, doc(robots=robots))
    assert msg == 'robot[2].id: "s1" is used by robot[1] too'


def test_cycle(tmp_path: Path) -> None:
    robots = [ROBOTS[0], 'id = "a"\nparent = "b"\npose = [0, 0, 0]', 'id = "b"\nparent = "a"\npose = [1, 0, 0]']
    msg = error_of(tmp_path, doc(robots=robots))
    assert msg == 'robot[1].parent: "a" is in a cycle of parents'


def test_missing_root(tmp_path: Path) -> None:
    robots = ['id = "a"\nparent = "b"\npose = [0, 0, 0]', 'id = "b"\nparent = "a"\npose = [1, 0, 0]']
    msg = error_of(tmp_path, doc(robots=robots))
    assert_names_key(msg, "robot")
    assert "no robot without a parent" in msg and "exactly one root" in msg


def test_several_roots(tmp_path: Path) -> None:
    robots = [ROBOTS[0], ROBOTS[1], 'id = "x"\npose = [-2, 0, 0]']
    msg = error_of(tmp_path, doc(robots=robots))
    assert_names_key(msg, "robot[2].parent")
    assert "several robots have no parent (m, x)" in msg


def test_unknown_parent(tmp_path: Path) -> None:
    robots = [ROBOTS[0], ROBOTS[1], 'id = "s2"\nparent = "s9"\npose = [-2, 0, 0]']
    assert error_of(tmp_path, doc(robots=robots)) == 'robot[2].parent: "s9" is not a robot'


def test_own_parent(tmp_path: Path) -> None:
    robots = [ROBOTS[0], 'id = "s1"\nparent = "s1"\npose = [-1, 0, 0]']
    assert error_of(tmp_path, doc(robots=robots)) == 'robot[1].parent: "s1" is the robot itself'


def test_missing_pose(tmp_path: Path) -> None:
    robots = [ROBOTS[0], 'id = "s1"\nparent = "m"']
    msg = error_of(tmp_path, doc(robots=robots))
    assert_names_key(msg, "robot[1].pose")
    assert "missing" in msg


def test_missing_id(tmp_path: Path) -> None:
    msg = error_of(tmp_path, doc(robots=["pose = [0, 0, 0]"]))
    assert_names_key(msg, "robot[0].id")


@pytest.mark.parametrize("key", ["observer", "delay"])
def test_observer_or_delay_on_the_root(tmp_path: Path, key: str) -> None:
    line = "observer = { lambda1 = 2.0 }" if key == "observer" else "delay = 1.0"
    msg = error_of(tmp_path, doc(robots=with_robot(0, line)))
    assert_names_key(msg, f"robot[0].{key}")
    assert "the root has no parent" in msg


@pytest.mark.parametrize(
    "text",
    [
        b"duration = \n",
        b"[reference\ntype = 'circle'\n",
        b'name = "a"\nname = "b"\n',  # a key given twice
        b'name = "\xff\xfe"\n',  # not UTF-8
    ],
)
def test_bad_toml(tmp_path: Path, text: bytes) -> None:
    msg = error_of(tmp_path, text)
    assert msg.startswith("not valid TOML (")


def test_a_file_saved_with_a_utf8_byte_order_mark_loads(tmp_path: Path) -> None:
    """As Windows editors often save it: the BOM said "not valid TOML (Invalid statement (at line 1, column 1))"."""
    plain, bom, cr = (tmp_path / d / "s.toml" for d in ("plain", "bom", "cr"))
    for p in (plain, bom, cr):
        p.parent.mkdir()
    plain.write_text(doc())
    bom.write_bytes(b"\xef\xbb\xbf" + doc().encode().replace(b"\n", b"\r\n"))
    cr.write_bytes(doc().encode().replace(b"\n", b"\r"))  # old Mac line ends, which loaded before too
    assert repr(load_scenario(bom)) == repr(load_scenario(cr)) == repr(load_scenario(plain))  # (numpy: no ==)


def test_errors_in_a_file_with_a_byte_order_mark_say_where_the_editor_shows_them(tmp_path: Path) -> None:
    assert error_of(tmp_path, b"\xef\xbb\xbfduration = ?\n").endswith("(at line 1, column 12))")
    assert error_of(tmp_path, b'\xef\xbb\xbfname = "\xff"\n') == "not valid TOML (not UTF-8 text at byte 11)"
    # only the file's first three bytes are the mark: one further on is a character TOML does not allow
    assert error_of(tmp_path, b"duration = 10\n\xef\xbb\xbf\n").startswith("not valid TOML (")


def test_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "nowhere.toml"
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg == f"{p}: no such file, and not a built-in scenario (paper)"
    with pytest.raises(ScenarioError, match=r"^nope: no such file, and not a built-in scenario"):
        load_scenario("nope")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(tmp_path)  # a folder: swarm report's FOLDER given where its SCENARIO goes
    assert str(exc.value) == f"{tmp_path}: a folder, not a scenario: SCENARIO is a TOML file or a built-in name (paper)"


def test_both_formation_and_robots(tmp_path: Path) -> None:
    msg = error_of(tmp_path, doc(extra='[formation]\ntopology = "chain"\nrobots = 3'))
    assert_names_key(msg, "robot")
    assert "either [[robot]] entries or one [formation] table" in msg


def test_neither_formation_nor_robots(tmp_path: Path) -> None:
    msg = error_of(tmp_path, doc(robots=[]))
    assert_names_key(msg, "robot")
    assert "not both or neither" in msg


def test_missing_reference(tmp_path: Path) -> None:
    text = doc().replace('[reference]\ntype = "circle"', "")
    msg = error_of(tmp_path, text)
    assert_names_key(msg, "reference")
    assert "missing" in msg
    msg = error_of(tmp_path, doc(ref="radius = 2.0"))
    assert_names_key(msg, "reference.type")


@pytest.mark.parametrize("name", ["a/b", "a*", "a$", "a#", "a?", "a b", "@a"])
def test_name_not_a_key(tmp_path: Path, name: str) -> None:
    msg = error_of(tmp_path, doc(top=f'name = "{name}"'))
    assert_names_key(msg, "name")
    assert "Zenoh key" in msg


@pytest.mark.parametrize("rid", ["a/b", "a*", "a$", "a#", "a?", "a b", "@m"])
def test_id_not_a_key(tmp_path: Path, rid: str) -> None:
    robots = [f'id = "{rid}"\npose = [0, 0, 0]']
    msg = error_of(tmp_path, doc(robots=robots))
    assert_names_key(msg, "robot[0].id")
    assert "Zenoh key" in msg


@pytest.mark.parametrize("rid", ["a,b", 'a\\"b', "a\\nb"])
def test_id_not_a_csv_cell(tmp_path: Path, rid: str) -> None:
    # trajectory.csv is written without quoting, so an id must be a plain cell.
    robots = [f'id = "{rid}"\npose = [0, 0, 0]']
    msg = error_of(tmp_path, doc(robots=robots))
    assert_names_key(msg, "robot[0].id")
    assert "trajectory.csv cell" in msg


@pytest.mark.parametrize("rid", ["s->1", "->s", "s->"])
def test_id_not_one_side_of_a_link(tmp_path: Path, rid: str) -> None:
    # swarm launch names the robot's link "m->s->1", which swarm.faults.split_link cannot take apart.
    robots = [ROBOTS[0], f'id = "{rid}"\nparent = "m"\npose = [-1, 0, 0]']
    msg = error_of(tmp_path, doc(robots=robots))
    assert msg == f'robot[1].id: "{rid}" may not contain "->" (it separates PARENT->CHILD in a link\'s name)'


@pytest.mark.parametrize("rid", ["a\\tb", "a\\u00a0b"])
def test_id_without_whitespace(tmp_path: Path, rid: str) -> None:
    # Not only spaces: split_link refuses a link with any whitespace in it.
    msg = error_of(tmp_path, doc(robots=[f'id = "{rid}"\npose = [0, 0, 0]']))
    assert_names_key(msg, "robot[0].id")
    assert msg.endswith("may not contain whitespace (a link's name has none)")


def test_id_no_longer_than_a_message_carries(tmp_path: Path) -> None:
    from swarm.messages import MAX_ID

    assert load_text(tmp_path, doc(robots=[f'id = "{"m" * MAX_ID}"\npose = [0, 0, 0]'])).tree.ids == ("m" * MAX_ID,)
    msg = error_of(tmp_path, doc(robots=[f'id = "{"m" * (MAX_ID + 1)}"\npose = [0, 0, 0]']))
    assert_names_key(msg, "robot[0].id")
    assert f"is {MAX_ID + 1} characters long: the swarm's messages carry ids of at most {MAX_ID}" in msg


def test_ids_that_are_fine_in_a_link_still_load(tmp_path: Path) -> None:
    # A "-", a ">" or an "@" inside an id is fine: a link "a-->>b" splits at its first "->" as "a-" and ">b", and
    # --kill ID@T splits at its last "@".
    robots = ['id = "a-"\npose = [0, 0, 0]', 'id = ">b"\nparent = "a-"\npose = [-1, 0, 0]',
              'id = "c@1"\nparent = ">b"\npose = [-2, 0, 0]']
    sc = load_text(tmp_path, doc(robots=robots))
    assert sc.tree.ids == ("a-", ">b", "c@1")
    assert fault_option("a-->>b:drop=0.1", sc.tree).link == "a-->>b"


BEYOND = "the largest coordinate the swarm's messages carry"
EDGE = 999_999.0  # within MAX_ABS (1e6) of swarm.messages, by 1 m


def with_pose(i: int, pose: str) -> list[str]:
    """The default three robots, robot i at another pose."""
    out = list(ROBOTS)
    out[i] = out[i].split("\npose = ")[0] + f"\npose = {pose}"
    return out


@pytest.mark.parametrize(
    ("text", "key", "why"),
    [
        # A follower's messages are refused by its child, the root's by its own: the swarm deadlocks.
        (doc(robots=with_pose(0, "[2000001, 0, 0]")), "robot[0].pose[0]", f"must be within ±1e+06, {BEYOND}; "
                                                                          "got 2000001"),
        (doc(robots=with_pose(1, "[0, -1.5e6, 0]")), "robot[1].pose[1]", "got -1500000"),
        (doc(robots=with_pose(2, "[0, 0, 2e6]")), "robot[2].pose[2]", "got 2000000"),  # theta is in the pose too
        (doc(ref='type = "circle"\ncenter = [2000000, 0]'), "reference.center[0]",
         f"must be within ±1e+06, {BEYOND}; got 2000000"),
        (doc(ref=f'type = "circle"\ncenter = [0, {-EDGE}]\nradius = 1.5'), "reference.radius",
         f"the path may reach |y| = |center[1]| + radius = 1000000.5, beyond ±1e+06, {BEYOND}"),
        (doc(ref=f'type = "lissajous"\ncenter = [{EDGE}, 0]\namplitude = [-2, 1]'), "reference.amplitude[0]",
         f"the path may reach |x| = |center[0]| + |amplitude[0]| = 1000001, beyond ±1e+06, {BEYOND}"),
        (doc(ref='type = "lissajous"\ncenter = [0, -3e6]'), "reference.center[1]", "got -3000000"),
        (doc(ref='type = "waypoints"\npoints = [[0, 0], [1e7, 0], [0, 1]]'), "reference.points[1][0]",
         "got 10000000"),
    ],
)
def test_coordinates_beyond_what_messages_carry_are_refused(tmp_path: Path, text: str, key: str, why: str) -> None:
    msg = error_of(tmp_path, text)
    assert_names_key(msg, key)
    assert why in msg


def test_coordinates_up_to_what_messages_carry_load(tmp_path: Path) -> None:
    robots = [ROBOTS[0].replace("[0, 0, 0]", "[1e6, -1e6, 0]"), *ROBOTS[1:]]
    sc = load_text(tmp_path, doc(ref=f'type = "circle"\ncenter = [{EDGE}, 0]\nradius = 1', robots=robots))
    assert sc.robots[0].pose == (1e6, -1e6, 0.0) and sc.reference == Circle(center=(EDGE, 0.0), radius=1.0)
    sc = load_text(tmp_path, doc(ref=f'type = "lissajous"\ncenter = [{-EDGE}, {EDGE}]'))
    assert sc.reference == Lissajous(center=(-EDGE, EDGE))


def test_a_spline_between_waypoints_is_bounded_by_what_messages_carry(tmp_path: Path) -> None:
    """Waypoints all within MAX_ABS can still have a spline that overshoots it; the loader's bound is sound: a path
    it accepts stays within MAX_ABS everywhere, and this shape, shifted towards the edge, is refused before it
    leaves."""
    shape = np.array([[0.0, 0.0], [0.0, 10.0], [-10.0, 10.0], [-10.0, 0.0]])  # its spline bulges 1.875 m past x = 0
    loads: dict[float, bool] = {}
    for shift in np.arange(-30.0, 0.25, 0.5):  # up to the rightmost points on x = 1e6
        pts = [(float(x), float(y)) for x, y in shape + np.array([1e6 + shift, 0.0])]
        text = doc(ref='type = "waypoints"\npoints = [' + ", ".join(f"[{x!r}, {y!r}]" for x, y in pts) + "]")
        reach = float(np.abs(reference_state(Waypoints(points=tuple(pts)), np.linspace(0.0, 60.0, 60_001)).q).max())
        try:
            load_text(tmp_path, text)
        except ScenarioError as exc:
            assert "reference.points: between points[" in str(exc) and "the spline may reach |x|" in str(exc)
            loads[float(shift)] = False
        else:
            assert reach <= 1e6, shift
            loads[float(shift)] = True
    # Far inside it loads, and 2.5 m from the edge still (the bound is 2.22 m past the points, the bulge 1.875 m);
    # with points on the edge, within MAX_ABS themselves, the spline leaves it and the path is refused.
    assert loads[-30.0] and loads[-2.5] and not loads[0.0]
    assert reach > 1e6


def test_a_generated_formation_beyond_what_messages_carry_is_refused(tmp_path: Path) -> None:
    # The robots line up behind the path's start, one spacing apart: here past x = 1e6 though the circle is not.
    ref = 'type = "circle"\ncenter = [999999.5, 0]\nradius = 0.4'
    msg = error_of(tmp_path, doc(ref=ref, robots=[], extra='[formation]\ntopology = "chain"\nrobots = 3'))
    assert msg == f"formation: robot m would start at (1000000.05, -0.3), beyond ±1e+06, {BEYOND}"
    sc = load_text(tmp_path, doc(ref=ref, robots=with_pose(0, "[999999.5, 0, 0]")[:1]))
    with pytest.raises(ScenarioError, match=r"^--robots: robot m would start at \(1000000\.05, -0\.3\)"):
        with_generated_formation(sc, "chain", 3)


@pytest.mark.parametrize(("text", "message"), [
    (doc(ref='type = "foo\\nbar"'), 'reference.type: "foo\\nbar" is not one of lissajous, circle, waypoints'),
    (doc(robots=[ROBOTS[0], 'id = "s1"\nparent = "m\\nq"\npose = [-1, 0, 0]']), None),
    (doc(top='"foo\\nbar" = 1'), "foo\\nbar: unknown key"),
    (doc(top="dt = true"), "dt: expected a number, got true"),
    (doc(top="duration = 1979-05-27"), "duration: expected a number, got a date or time (1979-05-27)"),
    (doc(robots=[ROBOTS[0], 'parent = "m"\npose = [-1, 0, 0]']), "robot[1].id: missing: expected a non-empty string"),
])
def test_a_value_is_shown_as_the_file_wrote_it_on_one_line(tmp_path: Path, text: str, message: str | None) -> None:
    got = error_of(tmp_path, text)  # one line, whatever control characters the file's strings hold
    if message is not None:
        assert got.startswith(message), got
    else:
        assert "m\\nq" in got, got


def test_a_name_taken_from_the_files_name_says_where_it_came_from(tmp_path: Path) -> None:
    got = error_of(tmp_path, doc(), name="my run.toml")
    assert got == ('name: "my run" may not contain "/", "*", "$", "#", "?" or spaces (it is part of a Zenoh key) '
                   '(from the file\'s name: give the scenario a name = "..." key)')
    assert load_text(tmp_path, 'name = "myrun"\n' + doc(), name="my run.toml").name == "myrun"


def test_a_folder_named_like_a_built_in_does_not_hide_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "paper").mkdir()  # e.g. swarm sim paper --out paper
    monkeypatch.chdir(tmp_path)
    sc = load_scenario("paper")
    assert sc.name == "paper" and sc.tree.ids == ("m", "s1", "s2")


def test_robots_n_keeps_the_formation_tables_gains_spacing_and_observer(tmp_path: Path) -> None:
    """--robots N --topology T of a file with a [formation] table generates its robots with the table's gains,
    spacing and observer: with the table's own N and topology, the very same robots."""
    sc = load_text(tmp_path, 'delay = 2.0\n[reference]\ntype = "circle"\nradius = 2.0\n[formation]\ntopology = "star"\n'
                   'robots = 4\ngains = [3.0, 3.0, 3.0]\nspacing = 0.5\nobserver = { type = "position", lambda1 = 5.0, '
                   'lambda2 = 10.0, initial_error = [0.1, 0.1, 0.1] }\n')
    again = with_generated_formation(sc, "star", 4)
    assert again.robots == sc.robots
    bigger = with_generated_formation(sc, "chain", 6)
    assert all(r.gains == (3.0, 3.0, 3.0) and r.observer == sc.robots[1].observer for r in bigger.robots[1:])
    # (one spacing back and one across: spacing * sqrt(2) from its parent)
    assert math.dist(bigger.robots[1].pose[:2], bigger.robots[0].pose[:2]) == pytest.approx(0.5 * math.sqrt(2))
    # a file of [[robot]] tables has no such settings: the defaults
    paper = with_generated_formation(load_scenario("paper"), "chain", 3)
    assert paper.robots[1].gains == DEFAULT_GAINS_K and paper.robots[1].observer == ObserverSpec()


def test_a_tick_too_short_for_an_observer_says_short() -> None:
    with pytest.raises(ScenarioError) as exc:
        with_overrides(load_scenario("paper"), dt=1e-300)
    assert "dt = 1e-300 s is too short for robot s1's paper observer" in str(exc.value)
    assert "lengthen dt" in str(exc.value)


def test_an_observer_gain_of_the_wrong_type_names_both_forms(tmp_path: Path) -> None:
    got = error_of(tmp_path, doc(robots=with_robot(1, 'observer = { lambda2 = "1" }')))
    assert got == 'robot[1].observer.lambda2: expected a number or a list of 3 numbers [x, y, theta], got "1"'


def test_the_formation_fingerprint_tells_another_formation_or_path_apart() -> None:
    from swarm.scenario import formation_fingerprint, with_generated_formation, with_overrides

    paper = load_scenario("paper")
    assert formation_fingerprint(paper) == formation_fingerprint(load_scenario("paper"))
    assert formation_fingerprint(with_overrides(paper, duration=5.0)) == formation_fingerprint(paper)  # said apart
    # (A generated chain of 3 has the paper's ids, parents and delays: the same formation, whatever its poses.)
    assert formation_fingerprint(with_generated_formation(paper, "chain", 3)) == formation_fingerprint(paper)
    others = [with_generated_formation(paper, "tree", 5), with_generated_formation(paper, "chain", 5),
              replace(paper, reference=replace(paper.reference, amplitude=(2.0, 2.0)))]  # type: ignore[type-var]
    prints = {formation_fingerprint(sc) for sc in (paper, *others)}
    assert len(prints) == 4 and all(len(p) == 16 for p in prints)
