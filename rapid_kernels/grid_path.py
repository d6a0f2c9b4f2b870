"""A shortest 6-connected cell path through free cells, by A* in one Warp thread (CPU):
the topological planner's grid fallback (rapid_app.planning.topo.TopoPlanner.grid_path),
for rooms whose doors the roadmap's samples missed.

Unit step costs and the Manhattan distance to the target as the heuristic, which is
consistent on a 6-connected grid (a step changes it by exactly 1), so a cell's cost is
final once it is taken off the queue, and f = g + h never decreases. A step keeps f
(towards the target) or raises it by 2 (away from it): the open set is a deque holding
at most two f values, f at the front (pushed there, newest first: the search dives
towards the target along ties) and f + 2 at the back, the 0-2 form of the 0-1 BFS.
A cell whose cost improves is pushed again; its stale entry is skipped when popped.
Each cell keeps the direction to the neighbour it was last reached from; a cell's cost
is always above its parent's (costs only fall, and a fall resets the parent), so the
parent chain from the target strictly descends to the source in at most g(target)
steps: a shortest path.

Against the breadth-first search it replaced (rapid_kernels.kino_expand.bfs_steps from
the goal, stopping at the start) the path has the same length, but A* visits the cells
towards the target only: office's fallbacks reached 1.1-1.3 M of 1.6 M safe cells in the
BFS, ~100 ms each.

Cells are index triples of the grid of ``free`` (nonzero: free).
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

FOUND = 1
UNREACHABLE = 0
OVERFLOW = -1   # the deque filled up (shortest_cell_path then runs the BFS)

# The 6 face directions; parent[c] = d means c was reached from c + DIRS[d].
DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.int64)


@wp.func
def _manhattan(i: int, j: int, k: int, t: wp.vec3i) -> int:
    return wp.abs(i - t[0]) + wp.abs(j - t[1]) + wp.abs(k - t[2])


@wp.kernel
def _astar6(free: wp.array3d(dtype=wp.uint8), source: wp.vec3i, target: wp.vec3i,
            cost: wp.array3d(dtype=wp.int32),     # filled with -1 by the caller
            closed: wp.array3d(dtype=wp.uint8),   # filled with 0 by the caller
            parent: wp.array3d(dtype=wp.uint8),   # direction index of the cell reached from
            dq: wp.array(dtype=wp.int32),         # ring buffer of flat cell indices
            out: wp.array(dtype=wp.int32)):       # out[0]: FOUND, UNREACHABLE or OVERFLOW
    nx = free.shape[0]
    ny = free.shape[1]
    nz = free.shape[2]
    cap = dq.shape[0]
    cost[source[0], source[1], source[2]] = 0
    parent[source[0], source[1], source[2]] = wp.uint8(6)
    dq[0] = (source[0] * ny + source[1]) * nz + source[2]
    head = int(0)   # the front entry
    count = int(1)
    out[0] = UNREACHABLE
    while count > 0:
        x = int(dq[head])
        head = (head + 1) % cap
        count = count - 1
        i = x / (ny * nz)
        j = (x / nz) % ny
        k = x % nz
        if closed[i, j, k] != wp.uint8(0):
            continue   # a stale entry: the cell was taken with a lower cost
        closed[i, j, k] = wp.uint8(1)
        if i == target[0] and j == target[1] and k == target[2]:
            out[0] = FOUND
            return
        g1 = cost[i, j, k] + 1
        f = cost[i, j, k] + _manhattan(i, j, k, target)
        for d in range(6):
            a = i
            b = j
            c = k
            if d == 0:
                a = i + 1
            elif d == 1:
                a = i - 1
            elif d == 2:
                b = j + 1
            elif d == 3:
                b = j - 1
            elif d == 4:
                c = k + 1
            else:
                c = k - 1
            if a >= 0 and a < nx and b >= 0 and b < ny and c >= 0 and c < nz:
                if free[a, b, c] != wp.uint8(0) and closed[a, b, c] == wp.uint8(0):
                    old = cost[a, b, c]
                    if old < 0 or g1 < old:
                        if count == cap:
                            out[0] = OVERFLOW
                            return
                        cost[a, b, c] = g1
                        parent[a, b, c] = wp.uint8(d ^ 1)   # the opposite direction, back to (i, j, k)
                        y = (a * ny + b) * nz + c
                        if g1 + _manhattan(a, b, c, target) == f:
                            head = (head - 1 + cap) % cap   # same f: to the front
                            dq[head] = y
                        else:
                            dq[(head + count) % cap] = y    # f + 2: to the back
                        count = count + 1


def shortest_cell_path(free, source, target, *, capacity: int | None = None):
    """(P, 3) int64 cells from ``source`` to ``target`` (both included), a shortest
    6-connected path over the nonzero cells of ``free`` ((nx, ny, nz) bool/uint8 numpy, or
    a uint8 Warp array on the CPU, used in place); None when the two are not connected or
    either is not free. ``capacity``: the A* deque's entries (default: the grid's cell
    count); a search that fills it falls back to the breadth-first search (``bfs_cell_path``)."""
    if isinstance(free, wp.array):
        if not free.device.is_cpu:
            # The host planner's search: it reads the cost and parent arrays through host views.
            raise ValueError(f"shortest_cell_path: free is on {free.device}; the grid search runs on the CPU only")
        fw = free
        fnp = free.numpy()
    else:
        fnp = np.ascontiguousarray(free, np.uint8)
        fw = wp.array(fnp, dtype=wp.uint8, device="cpu")
    s = tuple(int(v) for v in source)
    t = tuple(int(v) for v in target)
    if not (fnp[s] and fnp[t]):
        return None
    shape = fnp.shape
    cost = wp.full(shape, -1, dtype=wp.int32, device="cpu")
    closed = wp.zeros(shape, dtype=wp.uint8, device="cpu")
    parent = wp.empty(shape, dtype=wp.uint8, device="cpu")
    cap = max(1, int(capacity) if capacity is not None else int(np.prod(shape)))
    out = wp.zeros(1, dtype=wp.int32, device="cpu")
    # Searched from the target, so the parent chain runs source -> target in path order.
    wp.launch(_astar6, dim=1, inputs=[fw, wp.vec3i(*t), wp.vec3i(*s)],
              outputs=[cost, closed, parent, wp.empty(cap, dtype=wp.int32, device="cpu"), out], device="cpu")
    status = int(out.numpy()[0])
    if status == OVERFLOW:
        return bfs_cell_path(fnp, s, t)
    if status != FOUND:
        return None
    par = parent.numpy()
    n = int(cost.numpy()[s])
    cells = np.empty((n + 1, 3), np.int64)
    c = np.array(s, np.int64)
    for m in range(n + 1):
        cells[m] = c
        if m < n:
            c = c + DIRS[par[c[0], c[1], c[2]]]
    return cells


def bfs_cell_path(free, source, target):
    """The same as ``shortest_cell_path`` (a shortest path; where several are, perhaps
    another one) by breadth-first step counts from the target (kino_expand.bfs_steps,
    stopping at the source) and a walk down them: the A*'s fallback and test reference."""
    from .kino_expand import bfs_steps

    free = np.ascontiguousarray(free, np.uint8)
    s = tuple(int(v) for v in source)
    t = tuple(int(v) for v in target)
    if not (free[s] and free[t]):
        return None
    steps = bfs_steps(free, t, faces=True, stop=s)
    if steps[s] < 0:
        return None
    n = np.array(free.shape)
    cells = [np.array(s, np.int64)]
    for k in range(int(steps[s]) - 1, -1, -1):  # down the step counts to the target
        nb = cells[-1] + DIRS
        ok = (nb >= 0).all(axis=1) & (nb < n).all(axis=1)
        nb = nb[ok]
        cells.append(nb[np.flatnonzero(steps[nb[:, 0], nb[:, 1], nb[:, 2]] == k)[0]])
    return np.array(cells)
