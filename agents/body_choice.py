"""``python -m agents --body MODULE:NAME``: the robot's body made by a factory of the user's (a real robot's driver)
instead of the simulated unicycle.

MODULE is an importable module (``mydriver``, ``lab.robots.driver``) or a Python file (``./driver.py``); NAME a
callable in it taking the robot's scenario entry and its start pose and returning a ``swarm.body.Body``.  Every
mistake (no such module or name, a callable that cannot be called with those two, a factory that raises, a body
without ``read_pose``/``apply``, a pose that is not three finite numbers) is one line naming the option, before
the robot joins the swarm; so is a body that fails during the run (``checked``), the robot's record kept.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from swarm.body import Body, BodyFactory, Pose
from swarm.messages import MAX_ABS
from swarm.scenario import RobotSpec


class BodyError(Exception):
    """A ``--body`` that cannot be used: one line naming it."""


class BodyFailedError(RuntimeError):
    """A ``--body`` that failed during the run (a call raised, or a pose read is not three finite numbers): one
    line naming it, as ``main_node`` prints a RuntimeError, the robot's record closed."""


def load_body_factory(text: str) -> BodyFactory:
    """The factory that ``--body MODULE:NAME`` names."""
    module_name, sep, name = text.rpartition(":")
    if not sep or not module_name or not name.isidentifier():
        raise BodyError(f"--body {text}: expected MODULE:NAME, e.g. mydriver:make_body or ./driver.py:make_body")
    module = _module(module_name, text)
    factory = getattr(module, name, None)
    if factory is None:
        raise BodyError(f"--body {text}: {module_name} has no {name}")
    if not callable(factory):
        kind = type(factory).__name__
        raise BodyError(f"--body {text}: {name} is {'an' if kind[0] in 'aeiou' else 'a'} {kind}, not a callable")
    return factory  # type: ignore[no-any-return]


def _module(module_name: str, text: str) -> ModuleType:
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise BodyError(f"--body {text}: no file {module_name}")  # as written (Path drops a ./)
        spec = importlib.util.spec_from_file_location(f"swarm_body_{path.stem}", path)
        if spec is None or spec.loader is None:
            raise BodyError(f"--body {text}: {path} cannot be imported")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # its dataclasses and pickling look it up there
        # Its own folder importable, as for `python driver.py`, so that it may import the modules beside it (the
        # robot's protocol, its constants); last on the path, so that none of them hides a package of this
        # project's or one installed.
        folder = str(path.resolve().parent)
        if folder not in sys.path:
            sys.path.append(folder)
        try:
            spec.loader.exec_module(module)
        except Exception as exc:
            raise BodyError(f"--body {text}: importing {path} failed: {_said(exc)}") from exc
        return module
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise BodyError(f"--body {text}: no module named {exc.name or module_name!r}") from exc
    except Exception as exc:
        raise BodyError(f"--body {text}: importing {module_name} failed: {_said(exc)}") from exc


def make_body(factory: BodyFactory, text: str, robot: RobotSpec, pose: Pose) -> Body:
    """The body ``factory`` (``--body text``) makes for ``robot`` at ``pose``, checked: its pose is read once, as the
    run reads it (``checked``).  (The simulated body is not made here: each read draws its noise, which the
    simulator draws once a tick.)"""
    problem = _call_problem(factory, robot, pose)
    if problem is not None:
        raise BodyError(f"--body {text}: {problem}")
    try:
        body = factory(robot, pose)
    except Exception as exc:
        raise BodyError(f"--body {text}: making the body of {robot.id} failed: {_said(exc)}") from exc
    if body is None:
        name = getattr(factory, "__name__", type(factory).__name__)
        raise BodyError(f"--body {text}: {name}(robot, pose) returned None, not a body (a forgotten return?)")
    missing = [m for m in ("read_pose", "apply") if not callable(getattr(body, m, None))]
    if missing:
        raise BodyError(f"--body {text}: the body has no {' and no '.join(f'{m}()' for m in missing)}")
    for method, args in (("read_pose", ()), ("apply", (0.0, 0.0, 0.01))):
        # Told before the robot joins, not as a TypeError at its first tick.
        problem = _method_problem(getattr(body, method), method, args)
        if problem is not None:
            raise BodyError(f"--body {text}: {problem}")
    try:
        checked(body, text).read_pose()
    except BodyFailedError as exc:  # before the robot joins: a usage error, as the others here
        raise BodyError(str(exc)) from exc
    return body


class CheckedBody:
    """The user's body as the robot drives it during the run: what its calls raise, and a pose that is not three
    finite numbers, become a ``BodyFailedError`` naming ``--body`` (not a traceback, nor a pose the robot would take
    for its own divergence)."""

    def __init__(self, body: Body, text: str) -> None:
        self.body, self.text = body, text

    def read_pose(self) -> Pose:
        q = self._call("read_pose")
        if bad_pose(q):
            raise BodyFailedError(f"--body {self.text}: read_pose() returned {_short(q)}, expected three finite "
                                  f"numbers (x, y, theta) within ±{MAX_ABS:g}")
        x, y, th = (float(v) for v in q)
        return x, y, th

    def apply(self, v: float, omega: float, dt: float) -> None:
        self._call("apply", v, omega, dt)

    def _call(self, method: str, *args: Any) -> Any:
        try:
            return getattr(self.body, method)(*args)
        except Exception as exc:
            raise BodyFailedError(f"--body {self.text}: {method}() failed: {_said(exc)}") from exc


class CheckedResettableBody(CheckedBody):
    """A ``CheckedBody`` whose body has ``reset(pose)``, for the swarm's Reset."""

    def reset(self, pose: Any) -> None:
        self._call("reset", pose)


def checked(body: Body, text: str) -> CheckedBody:
    """``body`` (``--body text``) as the robot drives it during the run (``CheckedBody``)."""
    resettable = callable(getattr(body, "reset", None))
    return CheckedResettableBody(body, text) if resettable else CheckedBody(body, text)


def _call_problem(factory: BodyFactory, robot: RobotSpec, pose: Pose) -> str | None:
    """Why ``factory(robot, pose)`` cannot be called, from its signature (a class whose ``__init__`` takes only the
    pose, a factory of other arguments), or None: told as such, not as a TypeError of a driver that failed."""
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # a builtin, say: it is called and its own error said
        return None
    try:
        signature.bind(robot, pose)
    except TypeError:
        name = getattr(factory, "__name__", type(factory).__name__)
        what = f"{name} is a class taking" if isinstance(factory, type) else f"{name} takes"
        factory_name = "make_body" if name == "make" else "make"
        return (f"{what} {signature}, but the body is made as {name}(robot, pose) (the robot's scenario entry, "
                f"its start pose): name a factory, e.g. def {factory_name}(robot, pose): return {name}(...)")
    return None


def _method_problem(method: Any, name: str, args: tuple[Any, ...]) -> str | None:
    """Why the body's ``name`` cannot be called with ``args``' arity, from its signature, or None."""
    try:
        signature = inspect.signature(method)
    except (TypeError, ValueError):
        return None
    try:
        signature.bind(*args)
    except TypeError:
        want = {"read_pose": "read_pose(self)", "apply": "apply(self, v, omega, dt)"}[name]
        return f"the body's {name} takes {signature}, but is called as {want}"
    return None


def bad_pose(q: Any) -> bool:
    """Whether ``q`` is not three finite numbers within the messages' bound."""
    try:
        values = [float(v) for v in q]
    except (TypeError, ValueError):
        return True
    return len(values) != 3 or not all(math.isfinite(v) and abs(v) <= MAX_ABS for v in values)


def _said(exc: Exception) -> str:
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
