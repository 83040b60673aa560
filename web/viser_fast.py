"""Updating viser nodes from the dashboard's 20 Hz loop without the per-call overhead of viser's setters.

viser's generic property setter casts every assigned value by the property's type hint; with numpy hints that
builds typing generics (``npt.NDArray[np.float32]``) several times per value, and per item of a tuple.  On this
machine that is ~100-170 µs per array assigned and ~2.9 ms per plot of 100 series, about 2 ms of every frame
with 100 robots.  A node's ``position`` setter compares with ``np.allclose`` first (~100 µs a label).

``FastProps(handle)`` assigns through the same steps minus that casting, for the values the dashboard builds
already in their final type: an array of the stored array's dtype (or of another float dtype for a float array),
a tuple of float64 arrays (a plot's data), a string.  Anything else, and any viser without these internals, goes
through viser's own setter.  ``label_mover`` does the same for a label's position.  ``tests/test_dashboard.py``
checks, on the installed viser, that both paths queue equal messages and that the fast one is taken.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

Mover = Callable[[Any, tuple[float, float, float]], None]


def _fast_value(current: Any, value: Any) -> tuple[bool, Any]:
    """(True, the value to store) when ``value`` needs no cast viser would make differently; else (False, None)."""
    if isinstance(current, np.ndarray) and type(value) is np.ndarray:
        same = value.dtype == current.dtype
        if same or (value.dtype.kind == "f" and current.dtype.kind == "f"):
            return True, value if same else value.astype(current.dtype)
        return False, None
    if (isinstance(current, tuple) and type(value) is tuple and value
            and all(type(v) is np.ndarray and v.dtype == np.float64 for v in value)):
        return True, tuple(v.copy() for v in value)  # viser stores copies too: the caller may reuse its arrays
    if type(current) is str and type(value) is str:
        return True, value
    return False, None


def assign(handle: Any, name: str, value: Any) -> None:
    """``setattr(handle, name, value)`` as viser's setter does it, without its type-hint casting when possible."""
    impl = handle.__dict__.get("_impl")
    props = getattr(impl, "props", None)
    queue = getattr(handle, "_queue_update", None)
    if props is None or queue is None or getattr(impl, "removed", True) or not hasattr(props, name):
        setattr(handle, name, value)  # viser's own path (and its error for a removed node)
        return
    current = getattr(props, name)
    fast, stored = _fast_value(current, value)
    if not fast:
        if type(value) in (bool, int, float) and type(current) is type(value) and current == value:
            return  # unchanged: viser's setter would send it to every browser again
        setattr(handle, name, value)
        return
    value = stored
    if isinstance(value, np.ndarray):
        if value.shape == current.shape:
            if np.array_equal(current, value):
                return
            current[:] = value
        else:
            setattr(props, name, value.copy())
        queued: Any = value.copy()  # neither the caller's array nor the stored one, as viser does
    else:
        if isinstance(value, str) and value == current:
            return
        setattr(props, name, value)
        queued = value
    queue(name, queued)
    handle._on_prop_assigned(name)


class FastProps:
    """A viser handle whose property assignments go through ``assign``; reads and methods go to the handle."""

    __slots__ = ("handle",)

    def __init__(self, handle: Any) -> None:
        object.__setattr__(self, "handle", handle)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.handle, name)

    def __setattr__(self, name: str, value: Any) -> None:
        assign(self.handle, name, value)


def set_position(handle: Any, xyz: tuple[float, float, float]) -> None:
    handle.position = xyz


def label_mover(server: Any, handle: Any) -> Mover:
    """How to move a label node: straight onto viser's scene-message queue when this viser has that path, else
    through the public ``position`` setter.  The scene moves a label only once its robot moved, so the setter's
    ``np.allclose`` comparison is not needed."""
    try:
        from viser import _messages

        queue = server.scene._queue_scene_message
        make = _messages.SetPositionMessage
        impl = handle._impl
        if not (isinstance(impl.name, str) and impl.position.shape == (3,)):
            return set_position
    except (ImportError, AttributeError):
        return set_position

    def move(h: Any, xyz: tuple[float, float, float]) -> None:
        impl = h._impl
        impl.position[:] = xyz
        queue(make(impl.name, xyz))

    return move
