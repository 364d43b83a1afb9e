"""A planning problem: a scenario with the grids derived from it, and query validation.

`prepare` is map building (the collision grid from the exact distance field, the coarse grid
of the holonomic heuristic, the closed-list layout); it is shared by every planner and not part
of plan time. `validate_query` refuses unusable starts and goals with a message that says why.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import numpy as np

from nhastar_jax import exact, geometry, raster, runtime
from nhastar_jax.config import PlannerConfig
from nhastar_jax.motion import (
    Grid,
    MotionConfig,
    Primitives,
    Vehicle,
    make_primitives,
    poses_free,
)
from nhastar_jax.collision import free_need, grid_of
from nhastar_jax.world import Scenario, footprint_clear

#: Closed-list cell ids travel through the jitted step as float32, exact below 2**24.
MAX_CLOSED_CELLS = 2 ** 24


class PlanningError(ValueError):
    """The query cannot be planned as given (start or goal invalid)."""


@dataclasses.dataclass(frozen=True)
class CellLayout:
    """Closed-list cells of xy_cell_m x xy_cell_m x (360 / n_yaw) deg over the map (the
    paper's 2 m x 2 m x 15 deg); heading bins centred on multiples of 360 / n_yaw deg. With
    `gears` = 2 every cell is split by the gear of the action that reached the pose (forward,
    start included / reverse)."""
    xy_cell_m: float
    nx: int
    ny: int
    n_yaw: int
    gears: int = 1

    @property
    def n_cells(self) -> int:
        return self.nx * self.ny * self.n_yaw * self.gears

    def refined(self, split_gears: bool = False) -> "CellLayout":
        """The layout of the refined search: cells of half the size in x and y, split by gear
        with `split_gears` (`search.refine_cells`, `search.refine_gears`)."""
        return dataclasses.replace(self, xy_cell_m=0.5 * self.xy_cell_m, nx=2 * self.nx, ny=2 * self.ny,
                                   gears=2 if split_gears else self.gears)

    def cell_of(self, pose, origin_xy, xp=np, direction=0.0):
        """(..., 3) poses -> (...) cell ids; the jitted step and the start node both use this.
        `direction` (broadcast against the poses' leading shape) is the gear that reached
        them (+1, -1, 0 at the start); it counts only with `gears` = 2."""
        ix = xp.floor((pose[..., 0] - origin_xy[0]) / self.xy_cell_m)
        iy = xp.floor((pose[..., 1] - origin_xy[1]) / self.xy_cell_m)
        ix, iy = xp.clip(ix, 0, self.nx - 1), xp.clip(iy, 0, self.ny - 1)
        # Heading bins are centred on multiples of 360/n_yaw degrees: the most common headings
        # (0, 90, 180 deg: starts, goals, straight runs) sit mid-bin, never on a boundary where
        # a rounding error would flip the cell.
        width = 2 * math.pi / self.n_yaw
        yaw = xp.floor(xp.mod(pose[..., 2] + 0.5 * width, 2 * math.pi) / width)
        yaw = xp.clip(yaw, 0, self.n_yaw - 1)
        cell = (iy * self.nx + ix) * self.n_yaw + yaw
        if self.gears == 1:
            return cell
        return cell * 2 + (xp.asarray(direction) < 0)


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A scenario with its derived collision grid, coarse holonomic grid and cell layout."""
    scenario: Scenario
    vehicle: Vehicle
    motion: MotionConfig
    prims: Primitives
    grid: Grid
    footprint: exact.Footprint
    holo_blocked: np.ndarray
    cells: CellLayout
    occupancy: np.ndarray     # (H, W) bool obstacle raster: the condition image's obstacle layer
    occupancy_device: jax.Array   # the same raster as uint8 on the device, for the query's network
    map_time_s: float
    # which jitted variants have been compiled for this map (the search compiles before timing)
    warmed: set = dataclasses.field(default_factory=set, repr=False)
    # validate_query's verdict, once made (start and goal are fixed per problem)
    checked: dict = dataclasses.field(default_factory=dict, repr=False)
    # the scenario's frame: `scenario` is the query moved by -offset (float64) so that the map's
    # corner is near 0 and float32 grids keep their precision; paths are moved back by `plan`
    offset: tuple = (0.0, 0.0)
    source: Scenario | None = dataclasses.field(default=None, repr=False)   # the query as given
    # map building's parts [s] (`prepare`; `plan.py --verbose` prints them)
    map_times: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def query(self) -> Scenario:
        """The scenario in its own frame (what a returned path is checked against)."""
        return self.scenario if self.source is None else self.source


#: A map whose corner lies farther than this from 0 [m] is planned in a frame moved to it.
RECENTRE_M = 1000.0


def local_frame(scenario: Scenario) -> tuple[Scenario, tuple]:
    """The scenario moved by -offset (float64, whole metres) so that its map's corner is near
    0, and the offset; (scenario, (0, 0)) where it is near 0 already."""
    ox, oy = scenario.origin
    if max(abs(ox), abs(oy)) <= RECENTRE_M:
        return scenario, (0.0, 0.0)
    off = (float(math.floor(ox)), float(math.floor(oy)))
    shift = np.array(off)
    pose = lambda p: np.asarray(p, np.float64) - np.r_[shift, 0.0]                  # noqa: E731
    return dataclasses.replace(scenario, obstacles=tuple(np.asarray(p, np.float64) - shift for p in scenario.obstacles),
                               polylines=tuple(np.asarray(p, np.float64) - shift for p in scenario.polylines),
                               start=pose(scenario.start), goal=pose(scenario.goal),
                               origin=(ox - off[0], oy - off[1])), off


def prepare(scenario: Scenario, config: PlannerConfig = PlannerConfig()) -> Problem:
    """Derive the grids of a scenario (map building; not part of plan time). A map far from
    the origin (map-frame, UTM-like coordinates) is planned in a frame moved to its corner
    (`local_frame`); `search.plan` returns paths in the scenario's own frame."""
    runtime.use_sync_dispatch()        # before JAX starts: the search's tiny calls (runtime.py)
    t0 = time.perf_counter()
    source = scenario
    scenario, offset = local_frame(scenario)
    vehicle = scenario.vehicle_or_default
    prims = primitives(vehicle, config.motion)
    times = {"primitives": time.perf_counter() - t0}
    t = time.perf_counter()
    edges = raster.segments(scenario.obstacles, scenario.polylines)
    times["edges"] = time.perf_counter() - t
    grid, inside, occupancy = _grids(scenario, prims, config.motion, edges, times)
    t = time.perf_counter()
    fp = exact.make_footprint(edges, inside, scenario.origin,
                              (scenario.width_m, scenario.height_m), scenario.resolution_m, vehicle,
                              config.motion)
    times["exact_edges"], t = time.perf_counter() - t, time.perf_counter()
    cell = config.search.holo_cell_m
    coarse_hw = (math.ceil(scenario.height_m / cell), math.ceil(scenario.width_m / cell))
    # heuristics.blocked_cells's rule (distance + cell / sqrt 2 < clearance) as a mask
    clearance = min(0.5 * vehicle.width_m, vehicle.rear_overhang_m)
    blocked = raster.near_mask(coarse_hw, scenario.origin, cell, edges,
                               raster.inside(coarse_hw, scenario.origin, cell, scenario.obstacles),
                               clearance - cell / math.sqrt(2.0))
    times["holonomic_grid"] = time.perf_counter() - t
    s = config.search
    layout = CellLayout(s.xy_cell_m,
                        math.ceil(scenario.width_m / s.xy_cell_m) + 1,
                        math.ceil(scenario.height_m / s.xy_cell_m) + 1, s.n_yaw)
    # the refined search's layout must fit as well: cell ids travel as float32, exact below 2 ** 24
    most = layout.refined(s.refine_gears).n_cells if s.refine_cells else layout.n_cells
    if most > MAX_CLOSED_CELLS:
        raise PlanningError(f"{most:,} closed-list cells exceed {MAX_CLOSED_CELLS:,}: "
                            f"use larger search.xy_cell_m or yaw_cell_deg")
    occupancy_device = jax.device_put(occupancy.astype(np.uint8))
    return Problem(scenario, vehicle, config.motion, prims, grid, fp, blocked, layout, occupancy,
                   occupancy_device, time.perf_counter() - t0, offset=offset,
                   source=None if offset == (0.0, 0.0) else source, map_times=times)


def _grids(scenario: Scenario, prims: Primitives, motion: MotionConfig, edges: raster.Edges | None = None,
           times: dict | None = None):
    """The collision grid, the polygons' inside mask and the occupancy raster of a scenario, by
    row intervals (`raster`): a pixel is free where the exact distance from its centre to every
    obstacle and to the map's boundary is at least `collision.free_need` (what
    `collision.free_mask` asks of the exact distance field)."""
    times = {} if times is None else times
    t = time.perf_counter()
    sc = scenario
    edges = raster.segments(sc.obstacles, sc.polylines) if edges is None else edges
    grid, inside = _collision_grid(sc, prims, motion, edges)
    times["collision_grid"], t = time.perf_counter() - t, time.perf_counter()
    occupancy = raster.occupancy(sc.shape_hw, sc.origin, sc.resolution_m, sc.obstacles, sc.polylines, edges, inside)
    times["occupancy"] = time.perf_counter() - t
    return grid, inside, occupancy


def _collision_grid(sc: Scenario, prims: Primitives, motion: MotionConfig, edges: raster.Edges):
    """The collision grid and the polygons' inside mask (`_grids`)."""
    inside = raster.inside(sc.shape_hw, sc.origin, sc.resolution_m, sc.obstacles)
    need = free_need(sc.resolution_m, prims.disc_radius_m, motion.margin_m)
    near = raster.near_mask(sc.shape_hw, sc.origin, sc.resolution_m, edges, inside, need)
    return grid_of(~near, sc.origin, sc.resolution_m), inside


def collision_grid(scenario: Scenario, prims: Primitives, motion: MotionConfig) -> Grid:
    """The scenario's collision grid (`_grids`'s, without the occupancy raster)."""
    return _collision_grid(scenario, prims, motion, raster.segments(scenario.obstacles, scenario.polylines))[0]


@functools.lru_cache(maxsize=16)
def primitives(vehicle: Vehicle, motion: MotionConfig) -> Primitives:
    """`make_primitives`, memoised on its (frozen, hashable) arguments."""
    return make_primitives(vehicle, motion)


def make_pose_check(config: PlannerConfig = PlannerConfig()):
    """`pose_ok(scenario, pose)` for world.sample_scenario: the planner's own collision model.

    The grid of the last scenario's obstacles is kept in the closure, since the sampler asks
    many times about one map.
    """
    runtime.use_sync_dispatch()
    last: dict = {}

    def pose_ok(scenario: Scenario, pose) -> bool:
        key = (id(scenario.obstacles), id(scenario.polylines))
        if last.get("key") != key:
            prims = primitives(scenario.vehicle_or_default, config.motion)
            last.update(key=key, prims=prims, grid=collision_grid(scenario, prims, config.motion),
                        keep=(scenario.obstacles, scenario.polylines))   # keeps the ids alive and unique
        pose = np.asarray(pose, np.float64)
        return bool(np.all(np.isfinite(pose)) and check_poses(last["prims"], last["grid"], pose[None])[0])
    return pose_ok


_CHUNK = 512


def check_poses(prims: Primitives, grid: Grid, poses: np.ndarray) -> np.ndarray:
    """(N, 3) poses -> (N,) bool free, through the jitted checker in fixed-size chunks."""
    n = len(poses)
    out = np.empty(n, dtype=bool)
    for i in range(0, n, _CHUNK):
        chunk = np.zeros((_CHUNK, 3), np.float32)
        part = poses[i:i + _CHUNK]
        chunk[:len(part)] = part
        out[i:i + len(part)] = np.asarray(poses_free(prims, grid, chunk))[:len(part)]
    return out


def validate_query(problem: Problem) -> bool:
    """Raise PlanningError naming the problem if start or goal is unusable.

    Returns:
      True when start and goal pass the fast disc cover; False when one of them passes only the
      exact footprint test (it lies in the cover's conservative band): then the search must use
      the exact test from the start. The verdict is kept on the problem: `search.prewarm` and
      `warmup` make it before any clock starts, so no planner's time includes it.
    """
    if "fast" in problem.checked:
        return problem.checked["fast"]
    fast = True
    sc = problem.scenario
    for name, pose in (("start", sc.start), ("goal", sc.goal)):
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise PlanningError(f"{name} pose must be 3 finite numbers, got {pose.tolist()}")
        ox, oy = sc.origin
        if not (ox <= pose[0] <= ox + sc.width_m and oy <= pose[1] <= oy + sc.height_m):
            raise PlanningError(
                f"{name} ({pose[0]:.2f}, {pose[1]:.2f}) is off the map "
                f"[{ox:.2f}, {ox + sc.width_m:.2f}] x [{oy:.2f}, {oy + sc.height_m:.2f}]")
        if not check_poses(problem.prims, problem.grid, pose[None])[0]:
            where = (f"{name} ({pose[0]:.2f}, {pose[1]:.2f}, "
                     f"{math.degrees(float(geometry.wrap_angle(pose[2]))):.1f} deg)")
            if not footprint_clear(sc, pose):
                raise PlanningError(f"{where} is in collision: the car's body overlaps an obstacle "
                                    f"or leaves the map")
            if not bool(_exact_clear(problem.footprint, np.asarray(pose, np.float32)[None],
                                     problem.motion.margin_m)[0]):
                raise PlanningError(f"{where} is clear of obstacles but closer to one than the "
                                    f"{problem.motion.margin_m:g} m margin (motion.margin_m)")
            fast = False
    problem.checked["fast"] = fast
    return fast


#: The exact footprint test, jitted: validate_query calls it per query (eagerly it took ~5 ms).
_exact_clear = jax.jit(exact.poses_clear, static_argnums=2)
