"""The search tree and its frontier: Algorithm 1's open list O and closed set C.

The tree is Python lists, one entry per node id (the fastest per-item store in CPython). The
frontier is a `heapq` of (f, node id) with lazy deletion: a node superseded by a cheaper one
into its cell stays in the heap and is skipped when popped (`pop_live`).
"""
from __future__ import annotations

import heapq

import numpy as np


class Tree:
    """Nodes by id: pose, cost so far g, parent, the action that reached it (direction,
    steering, arc length), closed-list cell and Reeds-Shepp length to the goal."""

    def __init__(self):
        self.pose, self.g, self.parent, self.dir, self.steer, self.cell, self.h_rs, self.length = \
            ([] for _ in range(8))

    def add(self, pose, g, parent, direction, steer, cell, h_rs, length=0.0) -> int:
        self.length.append(length)
        self.pose.append(pose)
        self.g.append(g)
        self.parent.append(parent)
        self.dir.append(direction)
        self.steer.append(steer)
        self.cell.append(cell)
        self.h_rs.append(h_rs)
        return len(self.g) - 1

    def __len__(self) -> int:
        return len(self.g)

    def chain(self, nid: int) -> list[int]:
        """Node ids from the start to `nid`."""
        out = []
        while nid >= 0:
            out.append(nid)
            nid = self.parent[nid]
        return out[::-1]


class Frontier:
    """The open list over a tree, with the cheapest g found into each closed-list cell."""

    def __init__(self, tree: Tree, n_cells: int):
        self.tree, self.heap = tree, []
        self.best_g = [float("inf")] * n_cells
        self.closed = bytearray(n_cells)

    def __bool__(self) -> bool:
        return bool(self.heap)

    def push_if_cheaper(self, f: float, pose, g: float, parent: int, direction, steer, cell: int, h_rs,
                        length) -> bool:
        """Add a node with priority f unless its cell is closed or already reached as cheaply
        (Algorithm 1, lines 13-18)."""
        if self.closed[cell] or g >= self.best_g[cell]:
            return False
        self.best_g[cell] = g
        heapq.heappush(self.heap, (f, self.tree.add(pose, g, parent, direction, steer, cell, h_rs, length)))
        return True

    def push_successors(self, parent: int, cols: list, actions: list, dirs: list, steers: list) -> None:
        """Push every kept successor of node `parent` that is cheaper into its cell (Algorithm 1,
        lines 11-18), in the order `actions`; `cols` is its expansion as named columns of
        Python floats (`step.FIELDS`). `push_if_cheaper`'s test, inlined: this runs for every
        successor of every node, and a call per successor costs what the loop body does."""
        x, y, theta, cost, f_h, h_rs, cell, keep, _, length = cols[:10]
        g, closed, best_g, add = self.tree.g[parent], self.closed, self.best_g, self.tree.add
        for a in actions:
            if keep[a] < 0.5:
                continue
            c, g2 = int(cell[a]), g + cost[a]
            if closed[c] or g2 >= best_g[c]:
                continue
            best_g[c] = g2
            heapq.heappush(self.heap, (g2 + f_h[a], add((x[a], y[a], theta[a]), g2, parent, dirs[a], steers[a], c,
                                                        h_rs[a], length[a])))

    def push_start(self, f: float, pose, cell: int) -> None:
        self.best_g[cell] = 0.0
        heapq.heappush(self.heap, (f, self.tree.add(pose, 0.0, -1, 0.0, 0.0, cell, 0.0)))

    def pop_live(self, k: int) -> list[int]:
        """Up to k nodes of least f whose cells are still open, closing their cells
        (Algorithm 1, lines 5-6); superseded entries are dropped on the way."""
        out, tree, closed = [], self.tree, self.closed
        while self.heap and len(out) < k:
            _, nid = heapq.heappop(self.heap)
            cell = tree.cell[nid]
            if closed[cell] or tree.g[nid] > self.best_g[cell]:
                continue
            closed[cell] = 1
            out.append(nid)
        return out


class Draws:
    """Algorithm 2's U(0, 1) draws, one row of `n` per expanded node, drawn in blocks (64 rows,
    doubling up to 4,096): the same values in the same order as one `rng.random(n)` per node
    (NumPy's generators fill a block as consecutive calls would), without a generator call per
    node (~3 % of a paper-lot guided plan's time, measured)."""

    def __init__(self, seed: int, n: int):
        self.rng, self.n, self.rows, self.i, self.size = np.random.default_rng(seed), n, None, 0, 64

    def __call__(self) -> np.ndarray:
        if self.rows is None or self.i == len(self.rows):
            self.rows, self.i = self.rng.random((self.size, self.n), dtype=np.float32), 0
            self.size = min(2 * self.size, 4096)
        self.i += 1
        return self.rows[self.i - 1]
