"""Simple start-goal paths of a small graph by depth-first search, one kernel thread
(the topological planner's roadmap enumeration, rapid_app.planning.topo.raw_paths).

The graph is CSR: node v's neighbours are ``nbrs[offsets[v]:offsets[v + 1]]`` in the
order the search tries them. The search starts at node 0 and records every simple path
that reaches node 1, in the order a recursive DFS finds them, until ``max_paths`` are
found: a path of at most ``max_nodes`` nodes before the goal, and a branch is not entered
where ``len(path) + hops[u] > max_nodes`` (hops: a lower bound on the hops from u to the
goal; 0 everywhere walks every branch), and at most ``max_steps`` search steps (a step:
one neighbour tried or one back-up) are taken: the hop bound ignores the nodes already
on the path, so in a dense roadmap whose short routes are few the search can wander
through millions of long detours (an industrial query: 26 s for its 300 paths). Why a
kernel: the Python loop took ~0.16 s a forest query (~400 k steps of dict and set
operations), the thread a few ms.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _simple_paths(
    offsets: wp.array(dtype=wp.int32),
    nbrs: wp.array(dtype=wp.int32),
    hops: wp.array(dtype=wp.int32),
    max_nodes: int,
    max_paths: int,
    max_steps: int,
    # Scratch: on-path flags (V,), the path and each depth's next neighbour (max_nodes + 1,)
    on_path: wp.array(dtype=wp.int32),
    node: wp.array(dtype=wp.int32),
    nxt: wp.array(dtype=wp.int32),
    # Out: paths as node lists (max_paths, max_nodes + 1), their lengths, the count
    paths_out: wp.array2d(dtype=wp.int32),
    length_out: wp.array(dtype=wp.int32),
    count_out: wp.array(dtype=wp.int32),
    steps_out: wp.array(dtype=wp.int32),
):
    depth = int(0)
    node[0] = 0
    nxt[0] = offsets[0]
    on_path[0] = 1
    count = int(0)
    steps = int(0)
    while depth >= 0 and count < max_paths and steps < max_steps:
        steps += 1
        v = node[depth]
        if nxt[depth] >= offsets[v + 1]:  # neighbours exhausted: back up
            on_path[v] = 0
            depth -= 1
            continue
        u = nbrs[nxt[depth]]
        nxt[depth] = nxt[depth] + 1
        if on_path[u] != 0:
            continue
        if u == 1:
            for k in range(depth + 1):
                paths_out[count, k] = node[k]
            paths_out[count, depth + 1] = 1
            length_out[count] = depth + 2
            count += 1
            continue
        plen = depth + 1
        if plen >= max_nodes or plen + hops[u] > max_nodes:
            continue
        depth += 1
        node[depth] = u
        nxt[depth] = offsets[u]
        on_path[u] = 1
    count_out[0] = count
    steps_out[0] = steps


def simple_paths(order: list, hops: np.ndarray, max_nodes: int, max_paths: int, max_steps: int = 2**31 - 1,
                 *, stats: dict | None = None) -> list:
    """Node lists of the simple paths 0 -> 1 (module docstring), on the CPU. order[v]: node
    v's neighbours in search order (V lists); hops (V,) int lower bounds to the goal
    (use max_nodes + 1 for nodes that cannot reach it). ``stats``, if given, gets
    "steps" (steps taken)."""
    if int(max_nodes) < 1:
        raise ValueError(f"simple_paths: max_nodes {max_nodes} must be >= 1 (the start is a node)")
    if not 1 <= int(max_steps) <= 2**31 - 1:
        raise ValueError(f"simple_paths: max_steps {max_steps} must be in [1, 2**31 - 1]")
    V = len(order)
    counts = np.array([len(o) for o in order], np.int32)
    offsets = np.zeros(V + 1, np.int32)
    np.cumsum(counts, out=offsets[1:])
    flat = np.fromiter((u for o in order for u in o), np.int32, int(offsets[-1]))
    dev = "cpu"
    w = int(max_nodes) + 1
    paths = wp.zeros((int(max_paths), w), dtype=wp.int32, device=dev)
    lengths = wp.zeros(int(max_paths), dtype=wp.int32, device=dev)
    count = wp.zeros(1, dtype=wp.int32, device=dev)
    steps = wp.zeros(1, dtype=wp.int32, device=dev)
    wp.launch(_simple_paths, dim=1,
              inputs=[wp.array(offsets, dtype=wp.int32, device=dev),
                      wp.array(flat if flat.size else np.zeros(1, np.int32), dtype=wp.int32, device=dev),
                      wp.array(np.asarray(hops, np.int32), dtype=wp.int32, device=dev), int(max_nodes),
                      int(max_paths), int(max_steps), wp.zeros(V, dtype=wp.int32, device=dev),
                      wp.zeros(w, dtype=wp.int32, device=dev), wp.zeros(w, dtype=wp.int32, device=dev)],
              outputs=[paths, lengths, count, steps], device=dev)
    n = int(count.numpy()[0])
    if stats is not None:
        stats["steps"] = int(steps.numpy()[0])
    P, L = paths.numpy(), lengths.numpy()
    return [P[i, :L[i]].tolist() for i in range(n)]
