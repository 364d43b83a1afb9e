"""The search against a small scalar Hybrid A* written here, and the holonomic map against Dijkstra.

The scalar reference takes one successor at a time in float64 NumPy: successors from
`reference.expand_np` (its own kinematics), the holonomic term from a heapq Dijkstra, the
Reeds-Shepp term from the same table read with its own trilinear code, the same closed-list
cells and "replace if cheaper" rule, and the NumPy analytic shot. Node poses are stored in
float32 as the search stores them. It must find paths of the same cost as the jitted search.
"""
import heapq
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nhastar_jax import (
    analytic,
    heuristics,
    problem,
    reeds_shepp,
    reference,
    search,
    world,
)


def dijkstra(blocked: np.ndarray, goal_rc, cell_m: float) -> np.ndarray:
    h, w = blocked.shape
    dist = np.full((h, w), np.inf)
    dist[goal_rc] = 0.0
    heap = [(0.0, goal_rc)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < h and 0 <= cc < w and not blocked[rr, cc]:
                    nd = d + cell_m * (math.sqrt(2.0) if dr and dc else 1.0)
                    if nd < dist[rr, cc]:
                        dist[rr, cc] = nd
                        heapq.heappush(heap, (nd, (rr, cc)))
    return dist


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_holonomic_map_equals_dijkstra_on_random_maps(seed):
    rng = np.random.default_rng(seed)
    blocked = rng.random((23, 31)) < 0.3
    goal = (int(rng.integers(23)), int(rng.integers(31)))
    blocked[goal] = False
    hm = heuristics.holonomic_map(blocked, (0.0, 0.0), 0.5, ((goal[1] + 0.5) * 0.5, (goal[0] + 0.5) * 0.5))
    ref = dijkstra(blocked, goal, 0.5)
    got = np.asarray(hm.cost)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(ref))
    np.testing.assert_allclose(got[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-5)


def rs_lookup_scalar(table: np.ndarray, res: float, extent: float, pose, goal, rho: float) -> float:
    """Trilinear read of the unit-radius Reeds-Shepp table, one pose, float64."""
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x, y = (c * dx + s * dy) / rho, (-s * dx + c * dy) / rho
    phi = math.remainder(goal[2] - pose[2], 2 * math.pi)
    if phi >= math.pi:
        phi -= 2 * math.pi
    phi *= math.copysign(1.0, x + 1e-12) * math.copysign(1.0, y + 1e-12)
    ax, ay = abs(x), abs(y)
    if ax > extent or ay > extent:
        return math.hypot(x, y) * rho
    n, _, n_yaw = table.shape
    fx, fy = min(ax / res, n - 1.001), min(ay / res, n - 1.001)
    fp = (phi + math.pi) / (2 * math.pi / n_yaw)
    ix, iy, ip = math.floor(fx), math.floor(fy), math.floor(fp)
    tx, ty, tp = fx - ix, fy - iy, fp - ip
    v = 0.0
    for ddx, wx in ((0, 1 - tx), (1, tx)):
        for ddy, wy in ((0, 1 - ty), (1, ty)):
            for dp, wp in ((0, 1 - tp), (1, tp)):
                v += wx * wy * wp * table[ix + ddx, iy + ddy, (ip + dp) % n_yaw]
    return v * rho


def scalar_hybrid_astar(prob: problem.Problem, cfg) -> float:
    """Cost of the path a plain scalar Hybrid A* finds (inf if none)."""
    sc, s, veh = prob.scenario, cfg.search, prob.vehicle
    rho = veh.min_turn_radius_m
    goal = np.asarray(sc.goal, np.float64)
    cell = s.holo_cell_m
    grow, gcol = int((goal[1] - sc.origin[1]) // cell), int((goal[0] - sc.origin[0]) // cell)
    blocked = prob.holo_blocked.copy()
    blocked[grow, gcol] = False
    holo = dijkstra(blocked, (grow, gcol), cell)
    tab = search.rs_table()
    table = np.asarray(tab.length, np.float64)
    free = np.asarray(prob.grid.free)

    def heuristic(p):
        h = rs_lookup_scalar(table, tab.res, tab.extent, p, goal, rho)
        r, c = math.floor((p[1] - sc.origin[1]) / cell), math.floor((p[0] - sc.origin[0]) / cell)
        inside = 0 <= r < holo.shape[0] and 0 <= c < holo.shape[1]
        hh = max(holo[r, c] / heuristics.OCTILE_FACTOR - cell * math.sqrt(2.0), 0.0) if inside else math.inf
        return h, max(h, hh)

    # Cells are the search's definition, evaluated in float32 as the jitted step does: a
    # heading within rounding of a 15-degree boundary must fall on the same side in both.
    cell_f32 = jax.jit(lambda p: prob.cells.cell_of(p, jnp.asarray(sc.origin, jnp.float32), jnp))

    def cell_id(p):
        return int(cell_f32(jnp.asarray(p, jnp.float32)))

    start = tuple(float(v) for v in sc.start)
    h_rs0 = reeds_shepp.length_m(np.asarray(start), goal, rho)
    nodes = [(start, 0.0, 0.0, 0.0, float(h_rs0))]          # pose, g, dir, steer, h_rs
    best, closed = {cell_id(start): 0.0}, set()
    heap = [(s.heuristic_weight * h_rs0, 0)]
    since = 10 ** 9
    while heap:
        _, i = heapq.heappop(heap)
        pose, g, d0, st0, h_rs = nodes[i]
        c = cell_id(pose)
        if c in closed or g > best[c]:
            continue
        closed.add(c)
        since += 1
        if since >= max(1, int(h_rs / s.analytic_every_m)):
            since = 0
            shot = analytic.shot_np(prob, cfg.costs, s.analytic_paths, cfg.motion.substep_m, pose, d0, st0)
            if shot is not None:
                return g + shot.cost
        poses, _, costs, valid = reference.expand_np(pose, d0, st0, free, sc.origin, sc.resolution_m,
                                                     veh, cfg.motion, cfg.costs)
        steers = np.tile(np.asarray(prob.prims.steer, np.float64)[:cfg.motion.n_steer], 2)
        for a in range(len(costs)):
            if not valid[a]:
                continue
            p = tuple(float(v) for v in poses[a].astype(np.float32))       # stored as float32
            h_rs_a, h = heuristic(p)
            if not math.isfinite(h):
                continue
            ca, g2 = cell_id(p), g + float(costs[a])
            if ca in closed or g2 >= best.get(ca, math.inf):
                continue
            best[ca] = g2
            nodes.append((p, g2, 1.0 if a < cfg.motion.n_steer else -1.0, float(steers[a]), h_rs_a))
            heapq.heappush(heap, (g2 + s.heuristic_weight * h, len(nodes) - 1))
    return math.inf


def test_search_finds_the_scalar_reference_cost(fixed_problems, config):
    lots = [fixed_problems[n] for n in (1, 2, 3, 4)]
    check = problem.make_pose_check(config)
    for seed in (5, 17):
        sc = world.sample_scenario(np.random.default_rng(seed), pose_ok=check)
        lots.append(problem.prepare(sc, config))
    same = 0
    for pr in lots:
        r = search.plan(pr, config)
        ref = scalar_hybrid_astar(pr, config)
        assert r.success and math.isfinite(ref)
        # An exact tie in f (e.g. two mirror-symmetric nodes on either side of the goal) may be
        # broken differently by float32 and float64 arithmetic, and the searches then go on
        # to paths of different cost; everything else must agree to float precision.
        assert r.cost == pytest.approx(ref, rel=0.02), pr.scenario.name
        same += r.cost == pytest.approx(ref, rel=1e-5)
    assert same >= len(lots) - 1


def test_jitted_shot_matches_the_numpy_word_code(fixed_problems, config):
    """Same verdict and cost as `analytic.shot_np` (the NumPy Reeds-Shepp code), from poses
    along each fixed scenario's planned path (near the goal most shots succeed) and beside it."""
    from nhastar_jax import analytic
    rng = np.random.default_rng(4)
    agree = found = total = 0
    for n, pr in fixed_problems.items():
        shoot = search.step.shot_for(pr, config)
        path = search.plan(pr, config).path
        for row in path[::4]:
            pose = tuple(row[:3] + rng.normal(0, [0.05, 0.05, 0.02]) * rng.integers(0, 2))
            d, st = float(row[3]), float(rng.uniform(-0.6, 0.6))
            a = shoot(pose, d, st)
            b = analytic.shot_np(pr, config.costs, config.search.analytic_paths, config.motion.substep_m, pose, d, st)
            if b is not None and b.length_m > config.search.analytic_max_m:
                b = None                               # the jitted shot does not try such long words
            agree += (a is None) == (b is None) and (a is None or a.cost == pytest.approx(b.cost, rel=1e-4))
            found, total = found + (a is not None), total + 1
            if a is not None:                          # the returned samples end at the goal
                np.testing.assert_allclose(a.poses[-1, :2], pr.scenario.goal[:2], atol=1e-4)
    assert found >= 10 and agree >= total - 2, (found, agree, total)   # float32 may flip a grazing sample


def test_holonomic_term_never_exceeds_the_straight_line_in_free_space():
    rng = np.random.default_rng(1)
    blocked = np.zeros((40, 60), bool)
    for _ in range(5):
        goal = rng.uniform([0, 0], [30, 20])
        hm = heuristics.holonomic_map(blocked, (0.0, 0.0), 0.5, goal)
        xy = rng.uniform([0, 0], [30, 20], (2000, 2))
        h = np.asarray(heuristics.holonomic_lookup(hm, jnp.asarray(xy, jnp.float32)))
        euclid = np.hypot(*(xy - goal).T)
        assert np.all(h <= euclid + 1e-4)
        assert np.mean(h >= 0.8 * euclid - 1.0) > 0.95          # and it is not trivially small
