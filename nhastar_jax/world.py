"""Parking-lot world: the paper's lot, the random generator and the condition image; the
`Scenario` type (`scenario`) and its JSON format (`scenario_file`) are re-exported here.

Obstacles are polygons in metres (the truth); every grid is derived from them. Grids use
row i <-> y in [oy + i*res, oy + (i+1)*res), so images are drawn with origin='lower'.
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from nhastar_jax import geometry, raster, schema
from nhastar_jax.motion import Vehicle

from nhastar_jax.scenario import (MAX_CELLS, MAX_RESOLUTION_M, Scenario, ScenarioError,  # noqa: F401
                                  with_vehicle)
from nhastar_jax.scenario_file import (MAX_COORDINATE_M, load_scenario, save_scenario,  # noqa: F401
                                       scenario_from_dict, scenario_to_dict)


@dataclasses.dataclass(frozen=True)
class LotConfig:
    """The paper-like lot: one row of perpendicular slots above an aisle and a kerb strip."""
    width_m: float = 25.0
    height_m: float = 15.0
    resolution_m: float = 0.1
    n_slots: int = 9
    slot_width_m: float = 2.7
    slot_depth_m: float = 5.5
    kerb_m: float = 1.5                 # obstacle strip along the bottom edge
    parked_length_m: float = 4.6
    parked_width_m: float = 1.85
    parked_back_gap_m: float = 0.4      # parked car's far end to the back wall
    occupied_prob: float = 0.8          # chance that a non-target slot holds a car
    goal_back_gap_m: float = 0.8        # target car's far end to the back wall
    start_margin_m: float = 0.5         # start sampled at least this far inside the aisle box

    def problems(self) -> list[tuple[str, str]]:
        out = [(f.name, "must be positive") for f in dataclasses.fields(self)
               if f.name not in ("occupied_prob", "n_slots") and not getattr(self, f.name) > 0]
        if self.n_slots < 1:
            out.append(("n_slots", "must be at least 1"))
        if not 0 <= self.occupied_prob <= 1:
            out.append(("occupied_prob", "must lie in [0, 1]"))
        if self.n_slots * self.slot_width_m > self.width_m:
            out.append(("n_slots", "slots do not fit across width_m"))
        if self.kerb_m + self.slot_depth_m >= self.height_m:
            out.append(("slot_depth_m", "kerb and slots leave no aisle"))
        return out

    @property
    def slot_y0(self) -> float:
        return self.height_m - self.slot_depth_m

    @property
    def slot_x0(self) -> float:
        return 0.5 * (self.width_m - self.n_slots * self.slot_width_m)


def rectangle(cx: float, cy: float, length: float, width: float, heading: float = 0.0) -> np.ndarray:
    """(4, 2) corners of a rectangle centred at (cx, cy)."""
    c, s = math.cos(heading), math.sin(heading)
    local = np.array([[-length / 2, -width / 2], [length / 2, -width / 2],
                      [length / 2, width / 2], [-length / 2, width / 2]])
    return np.stack([cx + c * local[:, 0] - s * local[:, 1],
                     cy + s * local[:, 0] + c * local[:, 1]], axis=-1)


def lot_obstacles(lot: LotConfig, occupied: np.ndarray) -> list[np.ndarray]:
    """Obstacle polygons: the kerb strip and a parked car in every occupied slot."""
    obs = [np.array([[0.0, 0.0], [lot.width_m, 0.0], [lot.width_m, lot.kerb_m], [0.0, lot.kerb_m]])]
    for i in np.flatnonzero(occupied):
        cx = lot.slot_x0 + (i + 0.5) * lot.slot_width_m
        cy = lot.height_m - lot.parked_back_gap_m - 0.5 * lot.parked_length_m
        obs.append(rectangle(cx, cy, lot.parked_width_m, lot.parked_length_m))
    return obs


def goal_pose(lot: LotConfig, slot: int, heading: float, vehicle: Vehicle) -> np.ndarray:
    """Rear-axle goal pose in `slot`, heading +pi/2 (nose in) or -pi/2 (reversed in)."""
    cx = lot.slot_x0 + (slot + 0.5) * lot.slot_width_m
    cy = lot.height_m - lot.goal_back_gap_m - 0.5 * vehicle.length_m
    to_rear_axle = 0.5 * vehicle.length_m - vehicle.rear_overhang_m
    return np.array([cx, cy - math.sin(heading) * to_rear_axle, heading])


def lot_scenario(lot: LotConfig, occupied, slot: int, goal_heading: float, start,
                 vehicle: Vehicle | None = None, name: str = "") -> Scenario:
    """A lot scenario with the given occupancy, target slot and start pose."""
    occupied = np.asarray(occupied, dtype=bool).copy()
    occupied[slot] = False
    veh = vehicle or Vehicle()
    return Scenario(width_m=lot.width_m, height_m=lot.height_m, resolution_m=lot.resolution_m,
                    obstacles=tuple(lot_obstacles(lot, occupied)),
                    start=np.asarray(start, dtype=np.float64),
                    goal=goal_pose(lot, slot, goal_heading, veh), vehicle=vehicle, name=name)


def footprint_clear(scenario: Scenario, pose: np.ndarray, clearance_m: float = 0.0) -> bool:
    """Exact test: the body rectangle, grown by `clearance_m`, lies inside the map and off obstacles."""
    v = scenario.vehicle_or_default
    rect = geometry.footprint_corners(np.asarray(pose)[None], v.length_m + 2 * clearance_m,
                                      v.width_m + 2 * clearance_m, v.rear_overhang_m + clearance_m)
    ox, oy = scenario.origin
    if not np.all(np.isfinite(rect)):
        return False
    if (rect[..., 0].min() < ox or rect[..., 0].max() > ox + scenario.width_m or
            rect[..., 1].min() < oy or rect[..., 1].max() > oy + scenario.height_m):
        return False
    return not (any(geometry.rectangles_hit_polygon(rect, p)[0] for p in scenario.obstacles)
                or any(geometry.rectangles_hit_polyline(rect, p)[0] for p in scenario.polylines))


def sample_scenario(rng: np.random.Generator, lot: LotConfig = LotConfig(),
                    vehicle: Vehicle | None = None, pose_ok=None,
                    start_heading: float | None = None, max_tries: int = 1000,
                    name: str = "") -> Scenario:
    """Random scenario as the paper samples them.

    Start uniformly in the aisle with heading 0 or pi (or `start_heading`), goal in a random
    free slot with heading +-pi/2. Both must pass `pose_ok(scenario, pose)` (default: exact
    footprint test); the planner passes its own conservative check so that every sampled
    scenario is one it accepts.

    Raises:
      ScenarioError: no valid start found within `max_tries`.
    """
    pose_ok = pose_ok or footprint_clear
    slot = int(rng.integers(lot.n_slots))
    occupied = rng.random(lot.n_slots) < lot.occupied_prob
    goal_heading = float(rng.choice([math.pi / 2, -math.pi / 2]))
    base = lot_scenario(lot, occupied, slot, goal_heading, np.zeros(3), vehicle, name)
    if not pose_ok(base, base.goal):
        raise ScenarioError(f"goal in slot {slot} is in collision: check LotConfig dimensions")
    y_lo, y_hi = lot.kerb_m + lot.start_margin_m, lot.slot_y0 - lot.start_margin_m
    for _ in range(max_tries):
        heading = start_heading if start_heading is not None else float(rng.choice([0.0, math.pi]))
        start = np.array([rng.uniform(lot.start_margin_m, lot.width_m - lot.start_margin_m),
                          rng.uniform(y_lo, y_hi), heading])
        if pose_ok(base, start) and np.hypot(*(start[:2] - base.goal[:2])) > 3.0:
            return dataclasses.replace(base, start=start)
    raise ScenarioError(f"no collision-free start found in {max_tries} tries")


# ----------------------------------------------------------------------------- condition image

#: The condition image's arrows (`draw_arrow`; `inference.condition_image` draws the same):
#: shaft length, barb length, dot radius, line thickness [m], and the barbs' angle to the shaft.
ARROW_LENGTH_M, ARROW_HEAD_M, ARROW_RADIUS_M, ARROW_THICKNESS_M = 2.0, 0.7, 0.3, 0.2
ARROW_BARB_RAD = math.pi * 5 / 6


def draw_arrow(img: np.ndarray, pose, value: int, origin_xy, resolution_m: float,
               length_m: float = ARROW_LENGTH_M, head_m: float = ARROW_HEAD_M,
               radius_m: float = ARROW_RADIUS_M, thickness_m: float = ARROW_THICKNESS_M) -> None:
    """Burn an arrow (dot at the pose, shaft along the heading, two-barb head) into `img`."""
    h, w = img.shape
    x, y, th = (float(v) for v in pose)
    tip = np.array([x + length_m * math.cos(th), y + length_m * math.sin(th)])
    segs = [(np.array([x, y]), tip)]
    for barb in (ARROW_BARB_RAD, -ARROW_BARB_RAD):
        segs.append((tip, tip + head_m * np.array([math.cos(th + barb), math.sin(th + barb)])))
    xs = origin_xy[0] + (np.arange(w) + 0.5) * resolution_m
    ys = origin_xy[1] + (np.arange(h) + 0.5) * resolution_m
    pad = length_m + head_m + radius_m
    c0, c1 = np.searchsorted(xs, [x - pad, x + pad])
    r0, r1 = np.searchsorted(ys, [y - pad, y + pad])
    if c1 <= c0 or r1 <= r0:
        return
    px, py = np.meshgrid(xs[c0:c1], ys[r0:r1])
    mask = np.hypot(px - x, py - y) <= radius_m
    for a, b in segs:
        d = b - a
        t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / (d @ d), 0.0, 1.0)
        mask |= np.hypot(px - a[0] - t * d[0], py - a[1] - t * d[1]) <= 0.5 * thickness_m
    img[r0:r1, c0:c1][mask] = value


def condition_image(scenario: Scenario, occupancy: np.ndarray | None = None) -> np.ndarray:
    """The paper's condition c: (H, W) uint8, 0 free, 1 obstacle, 2 start arrow, 3 goal arrow.

    `occupancy` is the scenario's obstacle raster if map building made it already
    (`problem.Problem.occupancy`); then only the two arrows are drawn here.
    """
    if occupancy is None:
        occupancy = raster.occupancy(scenario.shape_hw, scenario.origin, scenario.resolution_m,
                                     scenario.obstacles, scenario.polylines)
    img = occupancy.astype(np.uint8)
    draw_arrow(img, scenario.start, 2, scenario.origin, scenario.resolution_m)
    draw_arrow(img, scenario.goal, 3, scenario.origin, scenario.resolution_m)
    return img


# ----------------------------------------------------------------------------- JSON format

def fixed_scenario_path(n: int) -> str:
    """Path of shipped fixed test scenario n (1..4)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return os.path.join(here, "configs", "scenarios", f"scenario_{n}.json")


def load_fixed_scenario(n: int) -> Scenario:
    if n not in (1, 2, 3, 4):
        raise ScenarioError(f"fixed scenarios are 1..4, got {n}")
    return load_scenario(fixed_scenario_path(n))


def as_sensor_map(scenario: Scenario, n_segments: int = 5000, n_points: int = 20000, seed: int = 0) -> Scenario:
    """The same lot as a fused sensor map describes it: the obstacles' boundaries as
    `n_segments` short segments (split in proportion to each edge's length) and `n_points`
    points drawn uniformly on them, no polygons (the size a parking stack hands over;
    `scripts/bench_map.py`). Nothing is added or moved: the free space is the same, except
    inside the polygons, which no path enters anyway."""
    rng = np.random.default_rng(seed)
    edges = [(p[i], p[(i + 1) % len(p)]) for p in map(np.asarray, scenario.obstacles) for i in range(len(p))]
    if not edges:
        return scenario
    a = np.array([e[0] for e in edges], np.float64)
    d = np.array([e[1] for e in edges], np.float64) - a
    length = np.hypot(d[:, 0], d[:, 1])
    share = np.maximum(1, np.round(n_segments * length / length.sum()).astype(int))
    lines = []
    for ai, di, k in zip(a, d, share):
        v = ai + np.linspace(0.0, 1.0, k + 1)[:, None] * di
        lines += [v[j:j + 2] for j in range(k)]
    pick = rng.choice(len(edges), n_points, p=length / length.sum())
    pts = a[pick] + rng.uniform(0.0, 1.0, (n_points, 1)) * d[pick]
    lines += [np.stack([q, q]) for q in pts]
    return dataclasses.replace(scenario, obstacles=(), polylines=tuple(lines),
                               name=f"{scenario.name} as {len(lines) - n_points} segments and {n_points} points")
