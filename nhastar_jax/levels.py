"""Hard parking levels graded like the HOPE benchmark: tight bays, angled bays, parallel slots,
walls, pillars and parked cars, where search is expensive.

A level is a frozen `LevelConfig` (the `level` section of an experiment; `configs/level_*.json`)
and every scenario of it is a pure function of (rng, level, vehicle): `sample_level_scenario`.
The map is always 25 m x 15 m at 0.1 m (the model's 150 x 250 grid). Slots line the top edge
(a wall); the free distance in front of them is the level's aisle, closed below by a wall.
Extra obstacles (pillars and boxes) stand in the aisle, never in front of the target slot, and
keep passages at least `passage_m` wide between each other and the aisle's sides, so the slot
stays reachable along the aisle. Starts are anywhere in the aisle with any heading, with
`start_clearance_m` of room around the car (not wedged against an obstacle), at least
`start_distance_m` from the goal; or, with `start_slot_prob`, parked in another slot of the row
(re-parking: leave it, then park). A parallel slot is parked in the direction of travel (the
goal's heading within 90 deg of the start's), as drivers do: a lane narrower than the car is
long leaves no room to turn around.
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from nhastar_jax.motion import Vehicle
from nhastar_jax.world import Scenario, ScenarioError, footprint_clear, rectangle

LEVELS = ("paper", "normal", "complex", "extreme")
KINDS = ("bay", "angled", "parallel")


@dataclasses.dataclass(frozen=True)
class LevelConfig:
    """One difficulty level. name "paper" means the paper's lot (the experiment's `lot`
    section); the other fields then play no part.

    Slot sizes are the car's (W width, L length) plus a margin drawn per scenario:
    bay width W + U(bay_extra_m), parallel slot length L + U(parallel_extra_m).
    """
    name: str = "paper"
    width_m: float = 25.0
    height_m: float = 15.0
    resolution_m: float = 0.1
    kinds: tuple = ("bay", "angled", "parallel")
    bay_extra_m: tuple = (0.85, 1.2)
    parallel_extra_m: tuple = (1.17, 1.67)
    bay_aisle_m: float = 7.0
    parallel_aisle_m: float = 4.5
    angled_deg: tuple = (45.0, 60.0)
    n_obstacles: int = 3
    obstacle_size_m: tuple = (0.4, 1.2)
    passage_m: float = 2.9
    occupied_prob: float = 0.8
    pose_noise_m: float = 0.1
    pose_noise_deg: float = 3.0
    start_margin_m: float = 0.3
    start_clearance_m: float = 0.5      # the start's footprint grown by this is clear
    start_distance_m: float = 4.0       # least distance between the start's and the goal's body centres
    # chance that the car starts parked in another slot of the row (nose or tail in, with the
    # parked cars' pose noise) and must leave it first: re-parking, where search is expensive
    start_slot_prob: float = 0.0

    def problems(self) -> list[tuple[str, str]]:
        out = []
        if self.name not in LEVELS:
            out.append(("name", f"must be one of {', '.join(LEVELS)}"))
        if not self.kinds or any(k not in KINDS for k in self.kinds):
            out.append(("kinds", f"must be a non-empty list of {', '.join(KINDS)}"))
        for k in ("bay_extra_m", "parallel_extra_m", "angled_deg", "obstacle_size_m"):
            v = getattr(self, k)
            if len(v) != 2 or not 0 <= v[0] <= v[1]:
                out.append((k, "must be [low, high] with 0 <= low <= high"))
        for k in ("width_m", "height_m", "resolution_m", "bay_aisle_m", "parallel_aisle_m", "passage_m"):
            if not getattr(self, k) > 0:
                out.append((k, "must be positive"))
        if self.n_obstacles < 0:
            out.append(("n_obstacles", "must be >= 0"))
        for k in ("occupied_prob", "start_slot_prob"):
            if not 0 <= getattr(self, k) <= 1:
                out.append((k, "must lie in [0, 1]"))
        return out


def _noisy_car(rng, cx, cy, heading, vehicle: Vehicle, level: LevelConfig) -> np.ndarray:
    n, d = level.pose_noise_m, math.radians(level.pose_noise_deg)
    return rectangle(cx + rng.uniform(-n, n), cy + rng.uniform(-n, n), vehicle.length_m, vehicle.width_m,
                     heading + rng.uniform(-d, d))


def _box(x0, y0, x1, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def _axle_to_centre_m(vehicle: Vehicle) -> float:
    """How far the body centre lies ahead of the rear axle."""
    return 0.5 * vehicle.length_m - vehicle.rear_overhang_m


def _goal_from_centre(cx, cy, heading, vehicle: Vehicle) -> np.ndarray:
    """Rear-axle pose of a car whose body centre is (cx, cy)."""
    back = _axle_to_centre_m(vehicle)
    return np.array([cx - back * math.cos(heading), cy - back * math.sin(heading), heading])


def _body_centre(pose, vehicle: Vehicle) -> np.ndarray:
    """Body centre (x, y) of a car at rear-axle pose `pose`: `_goal_from_centre` inverted."""
    return np.asarray(pose[:2], np.float64) + _axle_to_centre_m(vehicle) * np.array([math.cos(pose[2]),
                                                                                     math.sin(pose[2])])


def _parallel_goal_for(start, goal, vehicle: Vehicle) -> np.ndarray:
    """The parallel slot's goal in the direction of travel: a driver parks along the lane in the
    direction they were driving (heading within 90 deg of the start's), never turning around in
    an aisle narrower than the car is long; same footprint, the other rear-axle pose if needed."""
    if math.cos(start[2] - goal[2]) >= 0:
        return goal
    return _goal_from_centre(*_body_centre(goal, vehicle), float(np.mod(goal[2], 2 * math.pi) - math.pi), vehicle)


def _parked_row(rng, n: int, target: int, centre, heading: float, vehicle: Vehicle,
                level: LevelConfig) -> dict[int, np.ndarray]:
    """Parked cars in a row of `n` slots (`centre(i)` -> (x, y)), by slot: always beside the
    target, elsewhere with p = occupied_prob, none in the target."""
    return {i: _noisy_car(rng, *centre(i), heading, vehicle, level) for i in range(n)
            if i != target and (abs(i - target) == 1 or rng.random() < level.occupied_prob)}


class _Row(NamedTuple):
    """One slot row along the top edge: its parked cars by slot, the target's goal pose, the
    aisle's top (slot mouths) and width, the keep-out span in front of the target, and every
    slot's centre and axis heading (for a start parked in another slot)."""
    cars: dict
    goal: np.ndarray
    mouth: float
    aisle: float
    keep: tuple
    target: int
    slots: list          # [(cx, cy, axis heading)] per slot
    pitch: float         # slot spacing along the row [m]


def _slots(rng, kind: str, level: LevelConfig, vehicle: Vehicle):
    """Parked cars, the goal, the aisle's top (slot mouths), the aisle width and the keep-out
    span in front of the target slot, for one slot row along the top edge."""
    W, L, H, X = vehicle.width_m, vehicle.length_m, level.height_m, level.width_m
    if kind == "parallel":
        length = L + rng.uniform(*level.parallel_extra_m)
        depth = W + 0.6
        n = int((X - 1.0) // length)
        x0 = 0.5 * (X - n * length)
        t = int(rng.integers(1, n - 1))
        cy = H - 0.3 - 0.5 * W
        cars = _parked_row(rng, n, t, lambda i: (x0 + (i + 0.5) * length, cy), 0.0, vehicle, level)
        heading = float(rng.choice([0.0, math.pi]))
        goal = _goal_from_centre(x0 + (t + 0.5) * length, cy, heading, vehicle)
        mouth = H - depth
        aisle = level.parallel_aisle_m
        keep = (x0 + t * length - 1.0, x0 + (t + 1) * length + 1.0)
        return _Row(cars, goal, mouth, aisle, keep, t, [(x0 + (i + 0.5) * length, cy, 0.0) for i in range(n)],
                    length)
    width = W + rng.uniform(*level.bay_extra_m)
    depth = L + 0.7
    if kind == "bay":
        n = int((X - 1.0) // width)
        x0 = 0.5 * (X - n * width)
        t = int(rng.integers(1, n - 1))
        cy = H - 0.3 - 0.5 * L
        cars = _parked_row(rng, n, t, lambda i: (x0 + (i + 0.5) * width, cy), math.pi / 2, vehicle, level)
        heading = float(rng.choice([math.pi / 2, -math.pi / 2]))
        goal = _goal_from_centre(x0 + (t + 0.5) * width, cy, heading, vehicle)
        keep = (x0 + (t - 1) * width, x0 + (t + 2) * width)
        return _Row(cars, goal, H - depth, level.bay_aisle_m, keep, t,
                    [(x0 + (i + 0.5) * width, cy, math.pi / 2) for i in range(n)], width)
    # angled bays: slot axes at alpha to the aisle, leaning one way or the other
    alpha = math.radians(rng.uniform(*level.angled_deg))
    lean = float(rng.choice([1.0, -1.0]))
    axis = math.pi / 2 - lean * (math.pi / 2 - alpha)          # direction into the slot
    pitch = width / math.sin(alpha)
    # the slot's far corners stay 0.3 m below the top wall: (L + 0.4) along the axis and W / 2
    # across it, projected on y
    mouth = H - 0.3 - (L + 0.4) * math.sin(alpha) - 0.5 * W * math.cos(alpha)
    n = int((X - 2.0 - depth * math.cos(alpha)) // pitch)
    x0 = 0.5 * (X - n * pitch) - lean * 0.5 * depth * math.cos(alpha)
    t = int(rng.integers(1, n - 1))
    u = np.array([math.cos(axis), math.sin(axis)])

    def centre(i):
        return np.array([x0 + (i + 0.5) * pitch, mouth]) + u * (0.5 * L + 0.4)
    cars = _parked_row(rng, n, t, centre, axis, vehicle, level)
    heading = axis if rng.random() < 0.5 else axis - math.pi
    goal = _goal_from_centre(*centre(t), heading, vehicle)
    keep = (x0 + (t - 1) * pitch - 1.0, x0 + (t + 2) * pitch + 1.0)
    return _Row(cars, goal, mouth, level.bay_aisle_m, keep, t, [(*centre(i), axis) for i in range(n)], pitch)


def _longest_free_run(col_blocked: np.ndarray) -> np.ndarray:
    """(R, C) bool -> (C,) the longest run of free cells down each column."""
    free = ~col_blocked
    run = np.zeros(free.shape[1], np.int64)
    best = np.zeros(free.shape[1], np.int64)
    for row in free:
        run = np.where(row, run + 1, 0)
        best = np.maximum(best, run)
    return best


def _aisle_obstacles(rng, level: LevelConfig, y_lo: float, y_hi: float, keeps) -> list[np.ndarray]:
    """Pillars and boxes in the aisle, out of the keep-out spans [(x0, x1), ...] (in front of
    the target, and of a start parked in a slot), placed only while every cross-section of the aisle keeps a free passage of `passage_m`
    (tested on the obstacles' bounding boxes at 0.1 m)."""
    res = 0.1
    rows, cols = max(1, int(round((y_hi - y_lo) / res))), int(round(level.width_m / res))
    blocked = np.zeros((rows, cols), bool)
    need = int(math.ceil(level.passage_m / res))
    if rows < need:
        return []
    out = []
    lo, hi = level.obstacle_size_m
    for _ in range(300 * max(1, level.n_obstacles)):
        if len(out) == level.n_obstacles:
            break
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        if rng.random() < 0.4:                     # a box (a cart, a motorbike): longer one way
            a = rng.uniform(max(lo, 1.0), max(hi, 2.0))
        ang = float(rng.choice([0.0, math.pi / 2])) if rng.random() < 0.6 else rng.uniform(0, math.pi)
        side = rng.random()
        poly = rectangle(0.0, 0.0, a, b, ang)
        hw, hh = poly[:, 0].max(), poly[:, 1].max()
        if side < 0.35:                            # against the lower wall
            cy = y_lo + hh
        elif side < 0.55:                          # against the slot row
            cy = y_hi - hh
        else:
            cy = rng.uniform(y_lo + hh, y_hi - hh) if y_hi - y_lo > 2 * hh else y_lo + hh
        cx = rng.uniform(0.3 + hw, level.width_m - 0.3 - hw)
        if any(k0 - hw < cx < k1 + hw for k0, k1 in keeps):
            continue
        c0, c1 = max(0, int((cx - hw) / res)), min(cols, int(math.ceil((cx + hw) / res)))
        r0, r1 = max(0, int((cy - hh - y_lo) / res)), min(rows, int(math.ceil((cy + hh - y_lo) / res)))
        trial = blocked[:, c0:c1].copy()
        trial[r0:r1] = True
        if np.any(_longest_free_run(trial) < need):
            continue
        blocked[:, c0:c1] = trial
        out.append(poly + [cx, cy])
    return out


def sample(rng: np.random.Generator, exp, pose_ok=None, start_heading: float | None = None,
           name: str = "") -> Scenario:
    """A random scenario of the experiment's level: the paper's lot (`world.sample_scenario`
    on `exp.lot`) or a hard level (`sample_level_scenario` on `exp.level`)."""
    from nhastar_jax import world
    if exp.level.name == "paper":
        return world.sample_scenario(rng, exp.lot, vehicle=exp.vehicle, pose_ok=pose_ok,
                                     start_heading=start_heading, name=name)
    return sample_level_scenario(rng, exp.level, exp.vehicle, pose_ok=pose_ok,
                                 start_heading=start_heading, name=name,
                                 goal_clearance_m=exp.motion.margin_m)


def sample_level_scenario(rng: np.random.Generator, level: LevelConfig, vehicle: Vehicle,
                          pose_ok=None, start_heading: float | None = None, max_tries: int = 2000,
                          name: str = "", goal_clearance_m: float = 0.0) -> Scenario:
    """A random scenario of `level` (not "paper": that is `world.sample_scenario`).

    Raises:
      ScenarioError: no collision-free goal or start within `max_tries`.
    """
    if level.name == "paper":
        raise ValueError("the paper level is world.sample_scenario's lot")
    pose_ok = pose_ok or footprint_clear
    m = level.start_margin_m
    for _ in range(50):                        # layouts; a layout without a start is redrawn
        kind = str(rng.choice(list(level.kinds)))
        row = _slots(rng, kind, level, vehicle)
        goal, mouth = row.goal, row.mouth
        y_wall = max(0.0, mouth - row.aisle)
        keeps = [row.keep]
        in_slot = None                 # a start parked in another slot (drawn only if enabled)
        if start_heading is None and level.start_slot_prob > 0 and rng.random() < level.start_slot_prob:
            far = [i for i in range(len(row.slots)) if abs(i - row.target) >= 2]
            if far:
                in_slot = int(rng.choice(far))
                cx = row.slots[in_slot][0]
                keeps.append((cx - row.pitch - 1.0, cx + row.pitch + 1.0))
        obs = [car for i, car in row.cars.items() if i != in_slot]
        if y_wall > 0:
            obs.append(_box(0.0, 0.0, level.width_m, y_wall))
        obs += _aisle_obstacles(rng, level, y_wall, mouth, keeps)
        sc = Scenario(width_m=level.width_m, height_m=level.height_m, resolution_m=level.resolution_m,
                      obstacles=tuple(obs), start=np.zeros(3), goal=goal, vehicle=vehicle,
                      name=f"{name or level.name}-{kind}")
        # the goal need only be clear by the exact test: the planner searches a goal in its
        # disc cover's conservative band with the exact footprint test (a tight slot)
        if not footprint_clear(sc, goal, goal_clearance_m):
            continue
        goal_centre = _body_centre(goal, vehicle)
        if in_slot is not None:
            cx, cy, axis = row.slots[in_slot]
            n, d = level.pose_noise_m, math.radians(level.pose_noise_deg)
            heading = axis + (0.0 if rng.random() < 0.5 else math.pi) + rng.uniform(-d, d)
            heading = float(np.mod(heading + math.pi, 2 * math.pi) - math.pi)
            start = _goal_from_centre(cx + rng.uniform(-n, n), cy + rng.uniform(-n, n), heading, vehicle)
            if footprint_clear(sc, start, goal_clearance_m) and pose_ok(sc, start):
                g = _parallel_goal_for(start, goal, vehicle) if kind == "parallel" else goal
                return dataclasses.replace(sc, start=start, goal=g)
            continue                   # the parked start does not fit: redraw the layout
        for _ in range(max_tries // 10):
            heading = start_heading if start_heading is not None else float(rng.uniform(-math.pi, math.pi))
            start = np.array([rng.uniform(m, level.width_m - m), rng.uniform(y_wall + m, mouth - m), heading])
            far = np.hypot(*(_body_centre(start, vehicle) - goal_centre)) > level.start_distance_m
            if far and footprint_clear(sc, start, level.start_clearance_m) and pose_ok(sc, start):
                g = _parallel_goal_for(start, goal, vehicle) if kind == "parallel" else goal
                return dataclasses.replace(sc, start=start, goal=g)
    raise ScenarioError(f"level {level.name}: no layout with a collision-free goal and start in 50 draws"
                        + ("" if start_heading is None else f" (start heading fixed at {start_heading:.3f} rad)"))
