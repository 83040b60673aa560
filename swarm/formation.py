"""The formation tree: who follows whom, with what delay, and generated formations."""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from swarm.types import Array, IntArray

TOPOLOGIES = ("chain", "tree", "star")


class TreeError(ValueError):
    """A formation that is not a tree; ``index`` is the offending robot's position, ``field`` its key."""

    def __init__(self, index: int | None, field: str, message: str) -> None:
        super().__init__(message)
        self.index = index
        self.field = field


# The most robots a generated formation may have: a million robots' specs take about 1 GiB and 30 s to build; a
# hundred million would exhaust this kind of machine before the first tick.
MAX_GENERATED = 1_000_000


@dataclass(frozen=True)
class Tree:
    """A validated formation: robot ids, parent index per robot (-1 for the root), in file order."""

    ids: tuple[str, ...]
    parent: IntArray
    delay: Array  # each robot's own T behind its parent (0 for the root)

    @property
    def root(self) -> int:
        return int(np.flatnonzero(self.parent < 0)[0])

    @cached_property
    def _children(self) -> tuple[tuple[int, ...], ...]:
        """Each robot's children, in file order (built once: a tree of 10000 asks it 10000 times)."""
        kids: list[list[int]] = [[] for _ in self.ids]
        for i, p in enumerate(self.parent.tolist()):
            if p >= 0:
                kids[p].append(i)
        return tuple(map(tuple, kids))

    def children(self, i: int) -> list[int]:
        return list(self._children[i])

    def depth(self) -> IntArray:
        """Number of links from the root to each robot."""
        d = np.zeros(len(self.ids), dtype=np.int64)
        for i in self.breadth_first():
            if self.parent[i] >= 0:
                d[i] = d[self.parent[i]] + 1
        return d

    def total_delay(self) -> Array:
        """Each robot's delay behind the root: its place on the root's path."""
        tot = np.zeros(len(self.ids))
        for i in self.breadth_first():
            if self.parent[i] >= 0:
                tot[i] = tot[self.parent[i]] + self.delay[i]
        return tot

    def breadth_first(self) -> list[int]:
        """The robots from the root down, each robot's children in file order: every parent before its children."""
        order, queue = [], deque([self.root])
        while queue:
            i = queue.popleft()
            order.append(i)
            queue.extend(self._children[i])
        return order

    def index(self, robot_id: str) -> int:
        return self.ids.index(robot_id)

    def equal_total_delays(self, tol: float = 1e-9) -> list[tuple[str, str]]:
        """Pairs of robots with the same total delay: they converge onto the same point of the path."""
        tot = self.total_delay()
        order = np.argsort(tot, kind="stable")
        return [(self.ids[a], self.ids[b]) for a, b in itertools.pairwise(order) if abs(tot[a] - tot[b]) <= tol]

    def child_delay(self, i: int) -> float:
        """The longest delay of a child behind robot i (0 if it has none): how far into i's past a child that joins
        the run late reads."""
        return max((float(self.delay[c]) for c in self._children[i]), default=0.0)

    def grandchild_delay(self, i: int) -> float:
        """The longest delay of a grandchild behind robot i (0 if it has none): how far into i's past a grandchild
        re-attached to i after the death of its parent reads."""
        return max((float(self.delay[c] + self.delay[g]) for c in self._children[i] for g in self._children[c]),
                   default=0.0)

    def ancestors(self, i: int) -> list[int]:
        """Parent, grandparent, ... up to the root."""
        out = []
        while self.parent[i] >= 0:
            i = int(self.parent[i])
            out.append(i)
        return out


def build_tree(ids: list[str], parents: list[str | None], delays: list[float]) -> Tree:
    """Validate a formation: unique ids, known parents, exactly one root, no cycles."""
    seen: dict[str, int] = {}
    for i, rid in enumerate(ids):
        if rid in seen:
            raise TreeError(i, "id", f'"{rid}" is used by robot[{seen[rid]}] too')
        seen[rid] = i
    parent = np.full(len(ids), -1, dtype=np.int64)
    for i, p in enumerate(parents):
        if p is None:
            continue
        if p not in seen:
            raise TreeError(i, "parent", f'"{p}" is not a robot')
        if p == ids[i]:
            raise TreeError(i, "parent", f'"{p}" is the robot itself')
        parent[i] = seen[p]
    roots = [ids[i] for i in np.flatnonzero(parent < 0)]
    if not roots:
        raise TreeError(None, "parent", "no robot without a parent: the formation needs exactly one root")
    if len(roots) > 1:
        raise TreeError(
            int(np.flatnonzero(parent < 0)[1]),
            "parent",
            f"several robots have no parent ({', '.join(roots)}): the formation needs exactly one root",
        )
    # Walk up from each robot until a robot already known to reach the root: linear in the robot count.
    reaches_root = parent < 0
    for i in range(len(ids)):
        path: list[int] = []
        on_path: set[int] = set()
        j = i
        while not reaches_root[j]:
            if j in on_path:
                raise TreeError(i, "parent", f'"{ids[i]}" is in a cycle of parents')
            path.append(j)
            on_path.add(j)
            j = int(parent[j])
        reaches_root[path] = True
    return Tree(ids=tuple(ids), parent=parent, delay=np.asarray(delays, dtype=np.float64))


def generated_parents(topology: str, n: int, branching: int = 2) -> list[int]:
    """Parent index of robots 0..n-1 (-1 for the root) for a generated chain, tree or star.

    Robots are numbered breadth-first, so each parent's number is smaller than its children's.
    """
    if topology == "chain":
        return [-1, *list(range(n - 1))]
    if topology == "star":
        return [-1] + [0] * (n - 1)
    if topology == "tree":
        return [-1] + [(i - 1) // branching for i in range(1, n)]
    raise ValueError(f"unknown topology {topology!r} (one of {', '.join(TOPOLOGIES)})")


def generated_ids(n: int) -> list[str]:
    """The root is "m" (master), the others "s1", "s2", ... (slaves), as in the paper."""
    return ["m"] + [f"s{i}" for i in range(1, n)]


def generated_delays(parents: list[int], delay: float) -> list[float]:
    """Robot i gets total delay i * T, so every robot has its own place on the path."""
    return [0.0 if p < 0 else (i - p) * delay for i, p in enumerate(parents)]
