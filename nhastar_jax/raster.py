"""Obstacle rasters by row intervals: the pixel centres within a distance of an obstacle.

Map building uses the obstacle distance field only through thresholds: the collision grid
keeps the pixels at least `need` from every obstacle, the holonomic grid blocks the cells
nearer than the axle's clearance, the occupancy raster marks the pixels a sensed segment
passes within half a pixel diagonal of. Each is the union of the obstacles' capsules (a
segment grown by the threshold, a disc about a point) and the polygons' insides, and a convex
capsule meets a row of pixel centres in one interval of x, found in closed form. So a mask
costs O(segments x rows they span): one difference array and one cumulative sum per row,
instead of one pass over the whole grid per segment (`geometry.distance_field`, which stays the
reference: `tests/test_raster.py` checks them against each other away from float32 ties).
A fused sensor map of 5,000 segments and 20,000 points (the size a parking stack hands over)
took 30 s to build that way, 2026-12-22 (`scripts/bench_map.py`).

Everything is float64 NumPy; the inside test is the even-odd rule of
`geometry.points_in_polygon`, written per row (the same crossings, the same comparisons).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Edges(NamedTuple):
    """Every obstacle edge of a map: (E, 2) start and end points, the polygons' closed
    boundaries first (`polygon_edges` of them), then the polylines' segments (a point is a
    segment of length 0)."""
    a: np.ndarray
    b: np.ndarray
    polygon_edges: int

    @property
    def lines(self) -> tuple[np.ndarray, np.ndarray]:
        """The polylines' segments alone."""
        return self.a[self.polygon_edges:], self.b[self.polygon_edges:]


def segments(polygons, polylines=()) -> Edges:
    """The map's `Edges` (polylines of one vertex count are stacked in one call: a sensor map
    holds thousands of two-vertex ones)."""
    a = [np.asarray(p, np.float64).reshape(-1, 2) for p in polygons]
    b = [np.roll(p, -1, axis=0) for p in a]
    n_poly = sum(len(p) for p in a)
    by_count: dict[int, list] = {}
    for line in polylines:
        by_count.setdefault(len(line), []).append(line)
    for group in by_count.values():
        g = np.asarray(group, np.float64)                    # (m, V, 2)
        a.append(g[:, :-1].reshape(-1, 2))
        b.append(g[:, 1:].reshape(-1, 2))
    if not a:
        return Edges(np.zeros((0, 2)), np.zeros((0, 2)), 0)
    return Edges(np.concatenate(a), np.concatenate(b), n_poly)


def _centres(shape_hw, origin_xy, resolution_m):
    h, w = shape_hw
    xs = float(origin_xy[0]) + (np.arange(w) + 0.5) * resolution_m
    ys = float(origin_xy[1]) + (np.arange(h) + 0.5) * resolution_m
    return xs, ys


def _flat_spans(first, end):
    """For index spans [first, end) (E,): the pairs (span index, index) of every index in a
    span, as two flat arrays, span by span."""
    n = np.maximum(end - first, 0)
    idx = np.repeat(np.arange(len(first)), n)
    return idx, first[idx] + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)


def _rows_of(lo, hi, ys):
    """For spans [lo, hi] of y (E,): the pairs (span index, row) of the rows whose centre lies
    in the span, as two flat arrays."""
    return _flat_spans(np.searchsorted(ys, lo, "left"), np.searchsorted(ys, hi, "right"))


def capsule_rows(a: np.ndarray, b: np.ndarray, radius_m: float, ys: np.ndarray):
    """Each capsule (segment a-b grown by `radius_m`) row by row: (segment index, row, x_min,
    x_max) for every row of centres `ys` it meets; the row's points within the radius of the
    segment are x_min <= x <= x_max.

    On a row at height e above a, the capsule is the union over t in [0, 1] of intervals about
    a_x + t d_x of half-width sqrt(r^2 - (e - t d_y)^2): x_min (x_max) is a convex (concave)
    function of t, least (most) where e - t d_y = -/+ r s d_x / |d| (s the sign of d_y), so its
    extreme on the feasible t (|e - t d_y| <= r, 0 <= t <= 1) is at that t clipped. A point
    (a = b, most of a sensor map) is a disc: x = a_x -/+ sqrt(r^2 - e^2).
    """
    r = float(radius_m)
    point = (a[:, 0] == b[:, 0]) & (a[:, 1] == b[:, 1])
    out = []
    for is_point, sel in ((True, np.flatnonzero(point)), (False, np.flatnonzero(~point))):
        ax, ay, bx, by = a[sel, 0], a[sel, 1], b[sel, 0], b[sel, 1]
        i, row = _rows_of(np.minimum(ay, by) - r, np.maximum(ay, by) + r, ys)
        ax, ay, bx, by = ax[i], ay[i], bx[i], by[i]
        e = ys[row] - ay
        if not is_point:
            dx, dy = bx - ax, by - ay
            flat = dy == 0.0
            dy = np.where(flat, 1.0, dy)
            t0, t1 = (e - r) / dy, (e + r) / dy
            lo = np.where(flat, 0.0, np.maximum(np.minimum(t0, t1), 0.0))
            hi = np.where(flat, 1.0, np.minimum(np.maximum(t0, t1), 1.0))
            ok = (lo <= hi) & (~flat | (np.abs(e) <= r))
            lean = np.sign(dy) * dx / np.hypot(dx, np.where(flat, 0.0, dy)) * r     # |d| > 0: not a point
            t_min = np.where(flat, dx < 0, np.minimum(np.maximum((e - lean) / dy, lo), hi))
            t_max = np.where(flat, dx >= 0, np.minimum(np.maximum((e + lean) / dy, lo), hi))
            u_min, u_max = e - t_min * dy * ~flat, e - t_max * dy * ~flat
            x_min = ax + t_min * dx - np.sqrt(np.maximum(r * r - u_min * u_min, 0.0))
            x_max = ax + t_max * dx + np.sqrt(np.maximum(r * r - u_max * u_max, 0.0))
        else:           # a disc
            ok = np.abs(e) <= r
            w = np.sqrt(np.maximum(r * r - e * e, 0.0))
            x_min, x_max = ax - w, ax + w
        out.append((sel[i][ok], row[ok], x_min[ok], x_max[ok]))
    return tuple(np.concatenate(parts) for parts in zip(*out))


def _columns(x: np.ndarray, origin_x: float, resolution_m: float, side: str) -> np.ndarray:
    """The first column whose centre lies right of x ('right': strictly; 'left': or at x)."""
    q = (x - origin_x) / resolution_m - 0.5
    return (np.floor(q) + 1 if side == "right" else np.ceil(q)).astype(np.int64)


def _spans_to_counts(shape_hw, row, first, end) -> np.ndarray:
    """(H, W) int32: for how many of the column spans [first, end) of their rows each pixel lies."""
    h, w = shape_hw
    first, end = np.minimum(np.maximum(first, 0), w), np.minimum(np.maximum(end, 0), w)
    keep = first < end
    row, first, end = row[keep], first[keep], end[keep]
    width = w + 1
    diff = (np.bincount(row * width + first, minlength=h * width)
            - np.bincount(row * width + end, minlength=h * width))
    return np.cumsum(diff.reshape(h, width)[:, :w], axis=1).astype(np.int32)


def near_counts(shape_hw, origin_xy, resolution_m: float, a: np.ndarray, b: np.ndarray, radius_m: float,
                closed: bool = False) -> np.ndarray:
    """(H, W) int32: how many of the segments a-b pass within `radius_m` of each pixel centre
    (strictly nearer; with `closed`, at most that far)."""
    _, ys = _centres(shape_hw, origin_xy, resolution_m)
    if len(a) == 0:
        return np.zeros(shape_hw, np.int32)
    _, row, x_min, x_max = capsule_rows(a, b, radius_m, ys)
    ox = float(origin_xy[0])
    if closed:
        first, end = _columns(x_min, ox, resolution_m, "left"), _columns(x_max, ox, resolution_m, "right")
    else:
        first, end = _columns(x_min, ox, resolution_m, "right"), _columns(x_max, ox, resolution_m, "left")
    return _spans_to_counts(shape_hw, row, first, end)


def inside(shape_hw, origin_xy, resolution_m: float, polygons) -> np.ndarray:
    """(H, W) bool: pixel centres inside any polygon, by the even-odd rule of
    `geometry.points_in_polygon` (the same crossings and comparisons), row by row."""
    xs, ys = _centres(shape_hw, origin_xy, resolution_m)
    out = np.zeros(shape_hw, bool)
    if not len(polygons):
        return out
    owner = np.concatenate([np.full(len(p), k) for k, p in enumerate(polygons)])
    a, b, _ = segments(polygons)
    idx, row = _rows_of(np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1]), ys)
    a, b, owner = a[idx], b[idx], owner[idx]
    py = ys[row]
    cross = (a[:, 1] > py) != (b[:, 1] > py)
    a, b, owner, row, py = a[cross], b[cross], owner[cross], row[cross], py[cross]
    x = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    order = np.lexsort((x, row, owner))
    x, row = x[order], row[order]
    # each (polygon, row) holds an even number of crossings: a centre is inside between the
    # (2k-1)-th and the 2k-th (x >= the first, x < the second: an odd count strictly right of it)
    first = np.searchsorted(xs, x[0::2], "left")
    end = np.searchsorted(xs, x[1::2], "left")
    return _spans_to_counts(shape_hw, row[0::2], first, end) > 0


def near_walls(shape_hw, origin_xy, resolution_m: float, radius_m: float) -> np.ndarray:
    """(H, W) bool: pixel centres strictly nearer than `radius_m` to the map's boundary."""
    h, w = shape_hw
    xs, ys = _centres(shape_hw, origin_xy, resolution_m)
    ox, oy = float(origin_xy[0]), float(origin_xy[1])
    near_x = np.minimum(xs - ox, ox + w * resolution_m - xs) < radius_m
    near_y = np.minimum(ys - oy, oy + h * resolution_m - ys) < radius_m
    return near_y[:, None] | near_x[None, :]


def near_mask(shape_hw, origin_xy, resolution_m: float, edges: Edges, inside_mask: np.ndarray,
              radius_m: float, bounds_are_walls: bool = True) -> np.ndarray:
    """(H, W) bool: the pixel centres whose distance to the obstacles (as
    `geometry.distance_field` measures it: 0 inside a polygon) is below `radius_m`;
    `inside_mask` is the polygons' (`inside`)."""
    if radius_m <= 0.0:
        return np.zeros(shape_hw, bool)
    near = near_counts(shape_hw, origin_xy, resolution_m, edges.a, edges.b, radius_m) > 0
    near |= inside_mask
    if bounds_are_walls:
        near |= near_walls(shape_hw, origin_xy, resolution_m, radius_m)
    return near


def near_lists(shape_hw, origin_xy, resolution_m: float, a: np.ndarray, b: np.ndarray, radius_m: float,
               n_most: int) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel centre, the segments within `radius_m` of it (closed), where there are at
    most `n_most`: ((H, W, n_most) int32 segment indices, padded with the pixel's first one or
    0; (H, W) bool, True where the list holds them all)."""
    h, w = shape_hw
    _, ys = _centres(shape_hw, origin_xy, resolution_m)
    lists = np.zeros((h * w, n_most), np.int32)
    if len(a) == 0:
        return lists.reshape(h, w, n_most), np.ones(shape_hw, bool)
    seg, row, x_min, x_max = capsule_rows(a, b, radius_m, ys)
    ox = float(origin_xy[0])
    first, end = _columns(x_min, ox, resolution_m, "left"), _columns(x_max, ox, resolution_m, "right")
    counts = _spans_to_counts(shape_hw, row, first, end)
    ok = counts <= n_most
    # each span's pixels among the listed ones, without visiting the others
    listed = np.flatnonzero(ok.reshape(-1))
    span, at = _flat_spans(np.searchsorted(listed, row * w + np.clip(first, 0, w), "left"),
                           np.searchsorted(listed, row * w + np.clip(end, 0, w), "left"))
    pixel, seg = listed[at], seg[span]
    order = np.lexsort((seg, pixel))
    pixel, seg = pixel[order], seg[order]
    start = np.searchsorted(pixel, pixel, "left")
    lists[pixel, np.arange(len(pixel)) - start] = seg
    # pad each list with its first segment (any real edge keeps the exact test exact)
    have = counts.reshape(-1)[listed]
    pad = np.arange(n_most)[None, :] >= have[:, None]
    lists[listed] = np.where(pad, lists[listed, :1], lists[listed])
    return lists.reshape(h, w, n_most), ok


def occupancy(shape_hw, origin_xy, resolution_m: float, polygons, polylines=(), edges: Edges | None = None,
              inside_mask: np.ndarray | None = None) -> np.ndarray:
    """`geometry.occupancy` by row intervals: (H, W) bool, the pixel centres inside a polygon or
    within half a pixel diagonal of a polyline or point (the condition image's obstacle layer)."""
    occ = (inside(shape_hw, origin_xy, resolution_m, polygons) if inside_mask is None else inside_mask).copy()
    if len(polylines):
        edges = segments(polygons, polylines) if edges is None else edges
        occ |= near_counts(shape_hw, origin_xy, resolution_m, *edges.lines,
                           0.5 * resolution_m * np.sqrt(2.0), closed=True) > 0
    return occ
