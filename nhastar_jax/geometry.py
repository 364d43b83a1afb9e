"""Exact planar geometry in NumPy: footprints, polygon tests and distance fields.

Everything here is float64 NumPy and independent of the planner's grids and discs: it is the
"truth" the occupancy grid is derived from and the basis of the independent path checker.
"""
from __future__ import annotations

import numpy as np


def footprint_corners(poses: np.ndarray, length_m: float, width_m: float,
                      rear_overhang_m: float) -> np.ndarray:
    """Corners of the vehicle rectangle for rear-axle poses.

    Args:
      poses: (N, 3) array of x [m], y [m], heading [rad] of the rear-axle centre.
      length_m, width_m, rear_overhang_m: vehicle body dimensions.

    Returns:
      (N, 4, 2) corners, counter-clockwise: rear-right, front-right, front-left, rear-left.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    front = length_m - rear_overhang_m
    half_w = 0.5 * width_m
    local = np.array([[-rear_overhang_m, -half_w], [front, -half_w],
                      [front, half_w], [-rear_overhang_m, half_w]])
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    x = poses[:, None, 0] + c[:, None] * local[None, :, 0] - s[:, None] * local[None, :, 1]
    y = poses[:, None, 1] + s[:, None] * local[None, :, 0] + c[:, None] * local[None, :, 1]
    return np.stack([x, y], axis=-1)


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd test of points against a simple polygon (convex or concave, any orientation).

    Args:
      points: (..., 2) query points.
      polygon: (V, 2) vertices; the polygon closes implicitly.

    Returns:
      (...) bool, True strictly inside (points on the boundary may go either way).
    """
    pts = np.asarray(points, dtype=np.float64)
    px, py = pts[..., 0, None], pts[..., 1, None]
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    crosses = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_int = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return np.sum(crosses & (px < x_int), axis=-1) % 2 == 1


def _segments_intersect(p1, p2, q1, q2) -> np.ndarray:
    """Closed-segment intersection test, broadcast over leading axes of (..., 2) endpoints."""
    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - \
               (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    proper = (((d1 > 0) & (d2 < 0)) | ((d1 < 0) & (d2 > 0))) & \
             (((d3 > 0) & (d4 < 0)) | ((d3 < 0) & (d4 > 0)))

    def on_seg(a, b, c, d):  # c collinear with a-b and within its box
        return (d == 0) & (np.minimum(a[..., 0], b[..., 0]) <= c[..., 0]) & \
               (c[..., 0] <= np.maximum(a[..., 0], b[..., 0])) & \
               (np.minimum(a[..., 1], b[..., 1]) <= c[..., 1]) & \
               (c[..., 1] <= np.maximum(a[..., 1], b[..., 1]))

    touch = on_seg(q1, q2, p1, d1) | on_seg(q1, q2, p2, d2) | \
        on_seg(p1, p2, q1, d3) | on_seg(p1, p2, q2, d4)
    return proper | touch


def rectangles_hit_polygon(rects: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Exact intersection test of many rectangles (or any quads) with one polygon.

    Two simple polygons intersect iff an edge of one crosses an edge of the other or one
    contains a vertex of the other.

    Args:
      rects: (N, 4, 2) rectangle corners in order.
      polygon: (V, 2) polygon vertices.

    Returns:
      (N,) bool, True where the closed rectangle and the polygon share a point.
    """
    rects = np.asarray(rects, dtype=np.float64)
    poly = np.asarray(polygon, dtype=np.float64)
    corner_in_poly = points_in_polygon(rects, poly).any(axis=1)
    return _edges_cross(rects, poly, np.roll(poly, -1, axis=0)) | corner_in_poly | _vertex_in_rect(rects, poly)


def _edges_cross(rects: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) True where an edge of rectangle n meets one of the segments a[k]-b[k] (K, 2)."""
    r1 = rects[:, :, None, :]
    r2 = np.roll(rects, -1, axis=1)[:, :, None, :]
    return _segments_intersect(r1, r2, a[None, None], b[None, None]).any(axis=(1, 2))


def _vertex_in_rect(rects: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """(N,) True where one of the points `verts` (V, 2) lies in rectangle n (half-plane tests)."""
    e = np.roll(rects, -1, axis=1) - rects                              # (N, 4, 2)
    rel = verts[None, None, :, :] - rects[:, :, None, :]                # (N, 4, V, 2)
    cross = e[:, :, None, 0] * rel[..., 1] - e[:, :, None, 1] * rel[..., 0]
    return ((cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)).any(axis=1)


def _segment_distance(px, py, a, b, out) -> None:
    """out = min(out, distance from the points (px, py) to segment a-b), in place."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    t = np.clip(((px - a[0]) * dx + (py - a[1]) * dy) / max(dx * dx + dy * dy, 1e-18), 0.0, 1.0)
    np.minimum(out, np.hypot(px - (a[0] + t * dx), py - (a[1] + t * dy)), out=out)


def segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, 2) points, (E, 2) segment ends -> (P, E) Euclidean point-segment distances (the
    distance field's formula, per segment)."""
    px, py = np.asarray(points, np.float64)[:, 0], np.asarray(points, np.float64)[:, 1]
    out = np.full((len(px), len(a)), np.inf)
    for j, (aj, bj) in enumerate(zip(np.asarray(a, np.float64), np.asarray(b, np.float64))):
        _segment_distance(px, py, aj, bj, out[:, j])
    return out


def rectangles_hit_polyline(rects: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Exact test of many rectangles against one open polyline (a point: two equal vertices).

    Returns:
      (N,) bool, True where a closed rectangle and the polyline share a point.
    """
    rects = np.asarray(rects, dtype=np.float64)
    line = np.asarray(polyline, dtype=np.float64)
    return _edges_cross(rects, line[:-1], line[1:]) | _vertex_in_rect(rects, line)


def distance_field(shape_hw: tuple[int, int], origin_xy, resolution_m: float,
                   polygons: list[np.ndarray], bounds_are_walls: bool = True,
                   polylines: list[np.ndarray] = (), with_inside: bool = False):
    """Exact Euclidean distance from each pixel centre to the nearest obstacle.

    Args:
      shape_hw: (H, W) grid shape; row i spans y in [oy + i*res, oy + (i+1)*res).
      origin_xy: (2,) world coordinates of the grid's lower-left corner [m].
      resolution_m: pixel size [m].
      polygons: obstacle polygons, each (V, 2) in metres.
      bounds_are_walls: also measure the distance to the map's rectangular boundary.
      polylines: open obstacle boundaries (sensor segments), each (V >= 2, 2); a point is a
        polyline of two equal vertices. They have no inside.

    Returns:
      (H, W) float32 distances [m]; 0 at pixel centres inside an obstacle. With
      `with_inside`, also the (H, W) bool mask of pixel centres inside a polygon.
    """
    h, w = shape_hw
    ox, oy = float(origin_xy[0]), float(origin_xy[1])
    xs = ox + (np.arange(w) + 0.5) * resolution_m
    ys = oy + (np.arange(h) + 0.5) * resolution_m
    px, py = np.meshgrid(xs, ys)                                        # (H, W)
    dist = np.full((h, w), np.inf)
    if bounds_are_walls:
        dist = np.minimum.reduce([px - ox, ox + w * resolution_m - px,
                                  py - oy, oy + h * resolution_m - py])
    inside = inside_polygons(np.stack([px, py], axis=-1), polygons)
    for poly in polygons:
        poly = np.asarray(poly, dtype=np.float64)
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            _segment_distance(px, py, a, b, dist)
    for line in polylines:
        line = np.asarray(line, dtype=np.float64)
        for a, b in zip(line[:-1], line[1:]):
            _segment_distance(px, py, a, b, dist)
    dist[inside] = 0.0
    dist = dist.astype(np.float32)
    return (dist, inside) if with_inside else dist


def inside_polygons(pts: np.ndarray, polygons) -> np.ndarray:
    """(...) bool: the points (..., 2) inside any of the polygons (the one inside test of both
    the distance field and the occupancy raster)."""
    inside = np.zeros(pts.shape[:-1], dtype=bool)
    for poly in polygons:
        inside |= points_in_polygon(pts, np.asarray(poly, dtype=np.float64))
    return inside


def occupancy(shape_hw: tuple[int, int], origin_xy, resolution_m: float,
              polygons: list[np.ndarray], polylines: list[np.ndarray] = (),
              inside: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool grid, True where the pixel centre lies inside an obstacle polygon, or
    where a polyline (or point) passes within half a pixel diagonal of it.

    `inside`, the polygons' inside mask from `distance_field(..., with_inside=True)`, saves
    testing the polygons again (map building already did).
    """
    h, w = shape_hw
    if inside is None:
        xs = origin_xy[0] + (np.arange(w) + 0.5) * resolution_m
        ys = origin_xy[1] + (np.arange(h) + 0.5) * resolution_m
        inside = inside_polygons(np.stack(np.meshgrid(xs, ys), axis=-1), polygons)
    occ = inside.copy()
    if len(polylines):
        near = distance_field(shape_hw, origin_xy, resolution_m, [], False, polylines)
        occ |= near <= 0.5 * resolution_m * np.sqrt(2.0)
    return occ


def wrap_angle(theta):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi


def pixel_index(xy, origin_xy, resolution_m: float, shape_hw, xp=np):
    """World points -> grid pixels: the one world-to-pixel mapping of the project.

    Row i covers y in [oy + i*res, oy + (i+1)*res) and column j covers x likewise.

    Args:
      xy: (..., 2) points [m]; origin_xy: (2,) lower-left corner [m]; shape_hw: (H, W).
      xp: numpy or jax.numpy.

    Returns:
      row, col: (...) int32 indices clipped into the grid; inside: (...) bool, False for
      points off the grid or non-finite.
    """
    return pixel_index_xy(xy[..., 0], xy[..., 1], origin_xy, resolution_m, shape_hw, xp)


def pixel_index_xy(x, y, origin_xy, resolution_m: float, shape_hw, xp=np):
    """`pixel_index` of points given as separate x and y arrays (the same values).

    In jitted code, prefer it where x and y were computed apart: XLA:CPU vectorises loops over
    plain arrays, not over (..., 2) intermediates (3x faster on the 21,600 disc centres of a
    TPCAP node).
    """
    h, w = shape_hw
    col = xp.floor((x - origin_xy[0]) / resolution_m)
    row = xp.floor((y - origin_xy[1]) / resolution_m)
    finite = xp.isfinite(col) & xp.isfinite(row)
    col, row = xp.where(finite, col, -1.0), xp.where(finite, row, -1.0)
    inside = finite & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    return (xp.clip(row, 0, h - 1).astype(xp.int32), xp.clip(col, 0, w - 1).astype(xp.int32), inside)


def gear_switches(path: np.ndarray) -> int:
    """Direction changes between the motions of an (N, 4) path (x, y, heading, direction).

    Row i > 0 carries the direction of the motion that reached it; row 0 is the start pose,
    which no motion reached (its direction is only a label), so the count starts at row 1."""
    return int(np.count_nonzero(np.diff(np.asarray(path)[1:, 3]) != 0))
