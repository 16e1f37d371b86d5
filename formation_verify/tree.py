"""Leader-follower trees rooted at R0: the one home of tree traversal.

A tree is given by ``leaders``: ``leaders[i-1]`` is robot i's leader (0 = the virtual
reference R0), robots numbered 1..n. Every layer (the symbolic stack, the cascade bound
table, the numeric composition, the certificate envelope) walks the tree through these
functions. Validation (no cycle, indices in range) is :class:`formation_verify.spec.Formation`'s.
"""
from __future__ import annotations

from typing import Sequence

__all__ = ["children", "breadth_first", "levels", "path_to_root"]


def children(leaders: Sequence[int]) -> tuple[tuple[int, ...], ...]:
    """``children(leaders)[k]``: the robots whose leader is k (k = 0 is R0), ascending."""
    out: list[list[int]] = [[] for _ in range(len(leaders) + 1)]
    for robot, leader in enumerate(leaders, start=1):
        out[leader].append(robot)
    return tuple(tuple(c) for c in out)


def breadth_first(leaders: Sequence[int]) -> tuple[int, ...]:
    """All robots, leaders before followers (breadth first from R0, children ascending)."""
    kids = children(leaders)
    result, frontier = [], list(kids[0])
    while frontier:
        result.extend(frontier)
        frontier = [child for robot in frontier for child in kids[robot]]
    return tuple(result)


def levels(leaders: Sequence[int]) -> tuple[tuple[int, ...], ...]:
    """Robots grouped by depth (depth 1 = R0's followers), ascending robot index within a level."""
    depth = {0: 0}
    for robot in breadth_first(leaders):
        depth[robot] = depth[leaders[robot - 1]] + 1
    grouped: dict[int, list[int]] = {}
    for robot in range(1, len(leaders) + 1):
        grouped.setdefault(depth[robot], []).append(robot)
    return tuple(tuple(grouped[d]) for d in sorted(grouped))


def path_to_root(leaders: Sequence[int], i: int) -> tuple[int, ...]:
    """Robots from R0's child down to ``i`` (chain: ``(1, 2, ..., i)``; ``i = 0``: ``()``)."""
    path, robot = [], i
    while robot != 0:
        path.append(robot)
        robot = leaders[robot - 1]
    return tuple(reversed(path))
