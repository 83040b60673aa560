"""The formation tree (swarm/formation.py): validation, generated formations, delays and traversal."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.formation import (
    TOPOLOGIES,
    Tree,
    TreeError,
    build_tree,
    generated_delays,
    generated_ids,
    generated_parents,
)


def tree_of(parents: list[int], delay: float = 1.0) -> Tree:
    ids = generated_ids(len(parents))
    return build_tree(ids, [None if p < 0 else ids[p] for p in parents], generated_delays(parents, delay))


def test_paper_chain() -> None:
    t = build_tree(["m", "s1", "s2"], [None, "m", "s1"], [0.0, 3.0, 3.0])
    assert t.root == 0
    assert list(t.parent) == [-1, 0, 1]
    assert t.children(0) == [1] and t.children(2) == []
    assert list(t.depth()) == [0, 1, 2]
    np.testing.assert_array_equal(t.total_delay(), [0.0, 3.0, 6.0])
    assert t.breadth_first() == [0, 1, 2]
    assert t.ancestors(2) == [1, 0]
    assert t.index("s2") == 2
    assert t.equal_total_delays() == []


def test_any_fan_out_and_any_file_order() -> None:
    # The root need not come first; a robot may have any number of children.
    ids = ["a", "root", "b", "c", "d", "e"]
    parents: list[str | None] = ["root", None, "root", "root", "a", "a"]
    t = build_tree(ids, parents, [1.0, 0.0, 2.0, 3.0, 4.0, 5.0])
    assert t.root == 1
    assert t.children(1) == [0, 2, 3]
    assert t.children(0) == [4, 5]
    assert list(t.depth()) == [1, 0, 1, 1, 2, 2]
    np.testing.assert_array_equal(t.total_delay(), [1.0, 0.0, 2.0, 3.0, 5.0, 6.0])
    order = t.breadth_first()
    assert order[0] == 1 and sorted(order) == list(range(6))
    # Breadth first: every parent before its children, and depth never decreases.
    pos = {r: i for i, r in enumerate(order)}
    assert all(pos[int(t.parent[i])] < pos[i] for i in range(6) if t.parent[i] >= 0)
    assert all(d >= 0 for d in np.diff(t.depth()[order]))
    wide = build_tree(["m", *[f"s{i}" for i in range(50)]], [None, *["m"] * 50], [0.0, *range(1, 51)])
    assert len(wide.children(0)) == 50
    # How far back a grandchild re-attached to a robot reads: root -> a (1) -> e (5) is the longest.
    assert [t.grandchild_delay(i) for i in range(6)] == [0.0, 6.0, 0.0, 0.0, 0.0, 0.0]
    # How far back a child that joins late reads: its own delay, the longest of a robot's children's.
    assert [t.child_delay(i) for i in range(6)] == [5.0, 3.0, 0.0, 0.0, 0.0, 0.0]


def test_duplicate_id() -> None:
    with pytest.raises(TreeError) as exc:
        build_tree(["m", "s1", "s1"], [None, "m", "m"], [0.0, 1.0, 2.0])
    assert exc.value.index == 2 and exc.value.field == "id"
    assert "robot[1]" in str(exc.value)


def test_unknown_parent() -> None:
    with pytest.raises(TreeError) as exc:
        build_tree(["m", "s1", "s2"], [None, "m", "s9"], [0.0, 1.0, 2.0])
    assert exc.value.index == 2 and exc.value.field == "parent"
    assert str(exc.value) == '"s9" is not a robot'


def test_own_parent() -> None:
    with pytest.raises(TreeError) as exc:
        build_tree(["m", "s1"], [None, "s1"], [0.0, 1.0])
    assert exc.value.index == 1 and exc.value.field == "parent"


def test_no_root() -> None:
    with pytest.raises(TreeError) as exc:
        build_tree(["a", "b"], ["b", "a"], [1.0, 1.0])
    assert exc.value.index is None and exc.value.field == "parent"
    assert "exactly one root" in str(exc.value)


def test_several_roots() -> None:
    with pytest.raises(TreeError) as exc:
        build_tree(["m", "s1", "x"], [None, "m", None], [0.0, 1.0, 0.0])
    assert exc.value.index == 2 and exc.value.field == "parent"
    assert "m, x" in str(exc.value)


def test_cycle_beside_a_root() -> None:
    with pytest.raises(TreeError) as exc:
        build_tree(["m", "a", "b", "c"], [None, "c", "a", "b"], [0.0, 1.0, 1.0, 1.0])
    assert exc.value.index == 1 and exc.value.field == "parent"
    assert "cycle" in str(exc.value)


@pytest.mark.parametrize("topology", TOPOLOGIES)
@pytest.mark.parametrize("n", [1, 2, 3, 7, 40])
def test_generated_formations_are_trees_with_distinct_total_delays(topology: str, n: int) -> None:
    parents = generated_parents(topology, n, branching=3)
    assert len(parents) == n
    assert parents[0] == -1 and parents.count(-1) == 1
    assert all(0 <= p < i for i, p in enumerate(parents) if i > 0)  # numbered breadth first
    t = tree_of(parents, delay=2.0)
    np.testing.assert_allclose(t.total_delay(), 2.0 * np.arange(n))  # robot i is i T behind the root
    assert t.equal_total_delays() == []
    assert t.breadth_first() == list(range(n))


def test_generated_shapes() -> None:
    assert generated_parents("chain", 4) == [-1, 0, 1, 2]
    assert generated_parents("star", 4) == [-1, 0, 0, 0]
    assert generated_parents("tree", 7) == [-1, 0, 0, 1, 1, 2, 2]
    assert generated_parents("tree", 5, branching=4) == [-1, 0, 0, 0, 0]
    assert generated_parents("tree", 4, branching=1) == generated_parents("chain", 4)
    assert generated_ids(3) == ["m", "s1", "s2"]
    assert generated_delays([-1, 0, 0, 0], 3.0) == [0.0, 3.0, 6.0, 9.0]
    with pytest.raises(ValueError, match="ring"):
        generated_parents("ring", 3)
    t = tree_of(generated_parents("tree", 7))
    assert list(t.depth()) == [0, 1, 1, 2, 2, 2, 2]
    assert list(tree_of(generated_parents("star", 5)).depth()) == [0, 1, 1, 1, 1]
    assert list(tree_of(generated_parents("chain", 5)).depth()) == [0, 1, 2, 3, 4]


def test_equal_total_delays_are_detected() -> None:
    t = build_tree(["m", "s1", "s2", "s3"], [None, "m", "m", "s1"], [0.0, 3.0, 3.0, 3.0])
    assert t.equal_total_delays() == [("s1", "s2")]
    t = build_tree(["m", "a", "b", "c"], [None, "m", "a", "m"], [0.0, 1.0, 2.0, 3.0])  # c: 3, b: 1 + 2
    assert t.equal_total_delays() == [("b", "c")]
    assert t.equal_total_delays(tol=0.0) == [("b", "c")]
    nearly = build_tree(["m", "a", "b"], [None, "m", "m"], [0.0, 1.0, 1.0 + 1e-6])
    assert nearly.equal_total_delays() == []
    assert nearly.equal_total_delays(tol=1e-3) == [("a", "b")]
