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

import math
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
    """The map's `Edges`: each polyline's consecutive vertex pairs, from all polylines' vertices
    stacked in one array (a sensor map holds thousands of two-vertex ones)."""
    a = [np.asarray(p, np.float64).reshape(-1, 2) for p in polygons]
    b = [np.roll(p, -1, axis=0) for p in a]
    n_poly = sum(len(p) for p in a)
    if len(polylines):
        ends = np.cumsum(np.fromiter(map(len, polylines), np.int64, len(polylines)))
        v = np.concatenate(polylines).astype(np.float64, copy=False).reshape(-1, 2)
        starts = np.ones(len(v), bool)
        starts[ends[ends > 0] - 1] = False                   # a polyline's last vertex starts no segment
        i = np.flatnonzero(starts)
        a.append(v[i])
        b.append(v[i + 1])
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


_CHUNK_PAIRS = 1 << 14     # (capsule, row) pairs per pass: the temporaries stay in the cache


def capsule_spans(a: np.ndarray, b: np.ndarray, radius_m: float, shape_hw, origin_xy, resolution_m: float,
                  closed: bool = False):
    """Each capsule (segment a-b grown by `radius_m`; a = b is a disc) row by row, in chunks of
    about 16k (capsule, row) pairs: yields (segment index, row, first, end) for every row of
    pixel centres the capsule's y-extent spans; the row's centres strictly nearer than the radius
    to the segment (with `closed`, at most that far) are the columns first <= c < end (an empty
    span, end <= first, where the capsule misses the row). Chunks keep a sensor map's ~500k
    pairs in the cache: 3.3x faster than one pass over them all (2026-12-22, `bench_map.py`).

    On a row at height e above a, the capsule is the union over t in [0, 1] of intervals about
    a_x + t d_x of half-width sqrt(r^2 - (e - t d_y)^2): x_min (x_max) is a convex (concave)
    function of t, least (most) where e - t d_y = -/+ r s d_x / |d| (s the sign of d_y), so its
    extreme on the feasible t (|e - t d_y| <= r, 0 <= t <= 1) is at that t clipped. A point
    (a = b, most of a sensor map) is a disc: x = a_x -/+ sqrt(r^2 - e^2).
    """
    r, ox = float(radius_m), float(origin_xy[0])
    _, ys = _centres(shape_hw, origin_xy, resolution_m)
    point = (a[:, 0] == b[:, 0]) & (a[:, 1] == b[:, 1])
    for is_point in (True, False):
        sel = np.flatnonzero(point == is_point)
        if not len(sel):
            continue
        ax, ay, bx, by = (np.ascontiguousarray(c[sel, k]) for c in (a, b) for k in (0, 1))
        row0 = np.searchsorted(ys, np.minimum(ay, by) - r, "left")
        n = np.maximum(np.searchsorted(ys, np.maximum(ay, by) + r, "right") - row0, 0)
        total = np.cumsum(n)
        cuts = np.searchsorted(total, np.arange(_CHUNK_PAIRS, total[-1], _CHUNK_PAIRS), "left")
        for lo, hi in zip([0, *cuts], [*cuts, len(sel)]):
            if hi > lo:
                i, row = _flat_spans(row0[lo:hi], row0[lo:hi] + n[lo:hi])
                i += lo
                x_min, x_max, ok = _row_extent(i, ax, ay, bx, by, ys[row], r, is_point)
                if closed:
                    first, end = _columns(x_min, ox, resolution_m, "left"), _columns(x_max, ox, resolution_m, "right")
                else:
                    first, end = _columns(x_min, ox, resolution_m, "right"), _columns(x_max, ox, resolution_m, "left")
                yield sel[i], row, first, np.where(ok, end, first)


def _row_extent(i, ax, ay, bx, by, y, r, is_point):
    """`capsule_spans`'s closed form: capsule i's x-extent on its row at height y (x_min,
    x_max, and whether it meets the row at all), for each pair (i, y)."""
    ax, ay = ax[i], ay[i]
    e = y - ay
    if is_point:    # a disc
        w = np.sqrt(np.maximum(r * r - e * e, 0.0))
        return ax - w, ax + w, np.abs(e) <= r
    dx, dy = bx[i] - ax, by[i] - ay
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
    return x_min, x_max, ok


def _columns(x: np.ndarray, origin_x: float, resolution_m: float, side: str) -> np.ndarray:
    """The first column whose centre lies right of x ('right': strictly; 'left': or at x)."""
    q = x - origin_x                    # in place below: the chunks' temporaries stay few
    q /= resolution_m
    q -= 0.5
    if side == "right":
        np.floor(q, out=q)
        q += 1
    else:
        np.ceil(q, out=q)
    return q.astype(np.int64)


def _span_marks(shape_hw, row, first, end):
    """The difference array's +1 and -1 indices of column spans [first, end) of their rows
    (clipped to the map; an empty span's two marks cancel)."""
    w = shape_hw[1]
    first = np.clip(first, 0, w)
    end = np.clip(end, 0, w)
    np.maximum(end, first, out=end)
    base = row * (w + 1)
    first += base
    end += base
    return first, end


def _spans_to_counts(shape_hw, row, first, end) -> np.ndarray:
    """(H, W) int32: for how many of the column spans [first, end) of their rows each pixel lies."""
    return _counts_of([(row, first, end)], shape_hw)


def _counts_of(spans, shape_hw) -> np.ndarray:
    """`_spans_to_counts` of chunks of (row, first, end): one difference array, each chunk's
    marks added in place (np.add.at: no concatenated copy of a sensor map's ~500k spans)."""
    h, w = shape_hw
    diff = np.zeros(h * (w + 1), np.int64)
    for row, first, end in spans:
        up, down = _span_marks(shape_hw, row, first, end)
        np.add.at(diff, up, 1)
        np.subtract.at(diff, down, 1)
    return np.cumsum(diff.reshape(h, w + 1)[:, :w], axis=1).astype(np.int32)


def near_counts(shape_hw, origin_xy, resolution_m: float, a: np.ndarray, b: np.ndarray, radius_m: float,
                closed: bool = False) -> np.ndarray:
    """(H, W) int32: how many of the segments a-b pass within `radius_m` of each pixel centre
    (strictly nearer; with `closed`, at most that far)."""
    return _counts_of((span[1:] for span in capsule_spans(a, b, radius_m, shape_hw, origin_xy, resolution_m, closed)),
                      shape_hw)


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
    0; (H, W) bool, True where the list holds them all).

    Pixels that are surely crowded (`_crowded`) are decided first; the segments' capsules are
    then traced only for the segments that reach another pixel (on a fused sensor map every
    pixel of the 1 m table is crowded: 14.6 -> ~2 ms, 2026-12-22, `bench_map.py`)."""
    h, w = shape_hw
    lists = np.zeros((h * w, n_most), np.int32)
    if len(a) == 0:
        return lists.reshape(h, w, n_most), np.ones(shape_hw, bool)
    crowded = _crowded(shape_hw, origin_xy, resolution_m, a, radius_m, n_most)
    keep = _reaching(~crowded, origin_xy, resolution_m, a, b, radius_m)
    if not len(keep):
        return lists.reshape(h, w, n_most), np.zeros(shape_hw, bool)
    seg, row, first, end = (np.concatenate(c) for c in
                            zip(*capsule_spans(a[keep], b[keep], radius_m, shape_hw, origin_xy, resolution_m,
                                               closed=True)))
    seg = keep[seg]
    counts = _spans_to_counts(shape_hw, row, first, end)      # exact where not crowded
    ok = (counts <= n_most) & ~crowded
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


#: Slack [m] of `_crowded`'s bound against float64 rounding (maps are re-centred: |x| < 1e4 m).
_BOUND_EPS_M = 1e-6


def _crowded(shape_hw, origin_xy, resolution_m: float, a: np.ndarray, radius_m: float, n_most: int) -> np.ndarray:
    """(H, W) bool: pixels surely within `radius_m` (closed) of more than `n_most` segments. A
    segment is within the radius of a pixel centre c if its start point a is; a start point in
    the pixel at offset (di, dj) lies within res (sqrt(di^2 + dj^2) + 1 / sqrt 2) of c. So the
    start points counted in the pixels at offsets within radius - res / sqrt 2 are a lower bound
    of the count: one box sum of the start points' pixel histogram per offset."""
    h, w = shape_hw
    col = np.floor((a[:, 0] - float(origin_xy[0])) / resolution_m)
    row = np.floor((a[:, 1] - float(origin_xy[1])) / resolution_m)
    on = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    hist = np.bincount((row[on] * w + col[on]).astype(np.int64), minlength=h * w).reshape(h, w)
    k = int(radius_m / resolution_m) + 1
    di, dj = np.mgrid[-k:k + 1, -k:k + 1]
    sure = resolution_m * (np.hypot(di, dj) + 1 / math.sqrt(2.0)) <= radius_m - _BOUND_EPS_M
    padded = np.pad(hist, k)
    lower = np.zeros((h, w), np.int64)
    for i, j in zip(di[sure], dj[sure]):
        lower += padded[k + i:k + i + h, k + j:k + j + w]
    return lower > n_most


def _reaching(mask: np.ndarray, origin_xy, resolution_m: float, a: np.ndarray, b: np.ndarray,
              radius_m: float) -> np.ndarray:
    """The indices of the segments whose bounding box grown by `radius_m` (and a pixel, against
    rounding) holds the centre of a pixel of `mask`: every segment within the radius of one."""
    h, w = mask.shape
    integral = np.pad(np.cumsum(np.cumsum(mask, 0), 1), ((1, 0), (1, 0)))
    reach = radius_m + resolution_m
    ox, oy = float(origin_xy[0]), float(origin_xy[1])
    # the pixels whose centres the box holds (`_columns`), and up to one more on each side
    c0 = np.clip(_columns(np.minimum(a[:, 0], b[:, 0]) - reach, ox, resolution_m, "right") - 1, 0, w)
    c1 = np.clip(_columns(np.maximum(a[:, 0], b[:, 0]) + reach, ox, resolution_m, "left") + 1, 0, w)
    r0 = np.clip(_columns(np.minimum(a[:, 1], b[:, 1]) - reach, oy, resolution_m, "right") - 1, 0, h)
    r1 = np.clip(_columns(np.maximum(a[:, 1], b[:, 1]) + reach, oy, resolution_m, "left") + 1, 0, h)
    inside_box = integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0]
    return np.flatnonzero(inside_box > 0)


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
