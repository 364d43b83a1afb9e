"""Reeds-Shepp shortest paths, vectorised and array-library agnostic (NumPy or jax.numpy).

The 44 candidate words are the five families of Reeds & Shepp (1990), formulas 8.1-8.11 with
the corrections known from OMPL, each under time-flip, reflection and (for CCC and CCSC) the
backwards transform. `candidates` evaluates all of them at once for arrays of query poses; the
heuristic takes the minimum length, the analytic expansion samples the best few.

Units: `candidates` works on poses normalised by the turning radius; the wrappers in metres
are `length_m` and `shortest_paths`.
"""
from __future__ import annotations

import math

import numpy as np

PI = math.pi
HALF = 0.5 * math.pi

# Segment kinds: +1 left, 0 straight, -1 right (sign of the curvature).
_L, _S, _R = 1, 0, -1


def _mod2pi(xp, x):
    v = xp.fmod(x, 2 * PI)
    v = xp.where(v < -PI, v + 2 * PI, v)
    return xp.where(v > PI, v - 2 * PI, v)


def _polar(xp, x, y):
    return xp.sqrt(x * x + y * y), xp.arctan2(y, x)


def _tau_omega(xp, u, v, xi, eta, phi):
    delta = _mod2pi(xp, u - v)
    a = xp.sin(u) - xp.sin(delta)
    b = xp.cos(u) - xp.cos(delta) - 1.0
    t1 = xp.arctan2(eta * a - xi * b, xi * a + eta * b)
    t2 = 2.0 * (xp.cos(delta) - xp.cos(v) - xp.cos(u)) + 3.0
    tau = xp.where(t2 < 0, _mod2pi(xp, t1 + PI), _mod2pi(xp, t1))
    return tau, _mod2pi(xp, tau - u + v - phi)


def _lsl(xp, x, y, phi, eps):          # 8.1  L+ S+ L+
    u, t = _polar(xp, x - xp.sin(phi), y - 1.0 + xp.cos(phi))
    v = _mod2pi(xp, phi - t)
    return (t >= -eps) & (v >= -eps), t, u, v


def _lsr(xp, x, y, phi, eps):          # 8.2  L+ S+ R+
    u1, t1 = _polar(xp, x + xp.sin(phi), y - 1.0 - xp.cos(phi))
    u1 = u1 * u1
    ok = u1 >= 4.0
    u = xp.sqrt(xp.where(ok, u1 - 4.0, 0.0))
    t = _mod2pi(xp, t1 + xp.arctan2(2.0, u))
    v = _mod2pi(xp, t - phi)
    return ok & (t >= -eps) & (v >= -eps), t, u, v


def _lrl(xp, x, y, phi, eps):          # 8.3/8.4  L+ R- L
    u1, theta = _polar(xp, x - xp.sin(phi), y - 1.0 + xp.cos(phi))
    ok = u1 <= 4.0
    u = -2.0 * xp.arcsin(xp.clip(0.25 * u1, -1.0, 1.0))
    t = _mod2pi(xp, theta + 0.5 * u + PI)
    v = _mod2pi(xp, phi - t + u)
    return ok & (t >= -eps) & (u <= eps), t, u, v


def _lrlr_a(xp, x, y, phi, eps):       # 8.7  L+ R+ L- R-
    xi, eta = x + xp.sin(phi), y - 1.0 - xp.cos(phi)
    rho = 0.25 * (2.0 + xp.sqrt(xi * xi + eta * eta))
    ok = rho <= 1.0
    u = xp.arccos(xp.clip(rho, -1.0, 1.0))
    t, v = _tau_omega(xp, u, -u, xi, eta, phi)
    return ok & (t >= -eps) & (v <= eps), t, u, v


def _lrlr_b(xp, x, y, phi, eps):       # 8.8  L+ R- L- R+
    xi, eta = x + xp.sin(phi), y - 1.0 - xp.cos(phi)
    rho = (20.0 - xi * xi - eta * eta) / 16.0
    ok = (rho >= 0) & (rho <= 1)
    u = -xp.arccos(xp.clip(rho, -1.0, 1.0))
    ok = ok & (u >= -HALF)
    t, v = _tau_omega(xp, u, u, xi, eta, phi)
    return ok & (t >= -eps) & (v >= -eps), t, u, v


def _lrsl(xp, x, y, phi, eps):         # 8.9  L+ R-pi/2 S- L-
    rho, theta = _polar(xp, x - xp.sin(phi), y - 1.0 + xp.cos(phi))
    ok = rho >= 2.0
    r = xp.sqrt(xp.where(ok, rho * rho - 4.0, 0.0))
    u = 2.0 - r
    t = _mod2pi(xp, theta + xp.arctan2(r, -2.0))
    v = _mod2pi(xp, phi - HALF - t)
    return ok & (t >= -eps) & (u <= eps) & (v <= eps), t, u, v


def _lrsr(xp, x, y, phi, eps):         # 8.10  L+ R-pi/2 S- R-
    xi, eta = x + xp.sin(phi), y - 1.0 - xp.cos(phi)
    rho, theta = _polar(xp, -eta, xi)
    ok = rho >= 2.0
    t = theta
    u = 2.0 - rho
    v = _mod2pi(xp, t + HALF - phi)
    return ok & (t >= -eps) & (u <= eps) & (v <= eps), t, u, v


def _lrslr(xp, x, y, phi, eps):        # 8.11  L+ R-pi/2 S- L-pi/2 R+
    xi, eta = x + xp.sin(phi), y - 1.0 - xp.cos(phi)
    rho, _ = _polar(xp, xi, eta)
    ok = rho >= 2.0
    u = 4.0 - xp.sqrt(xp.where(ok, rho * rho - 4.0, 0.0))
    ok = ok & (u <= eps)
    t = _mod2pi(xp, xp.arctan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta))
    v = _mod2pi(xp, t - phi)
    return ok & (t >= -eps) & (v >= -eps), t, u, v


def _pattern(name, t, u, v, zero):
    if name == "tuv":
        return [t, u, v, zero, zero]
    if name == "vut":
        return [v, u, t, zero, zero]
    if name == "tu-uv":
        return [t, u, -u, v, zero]
    if name == "tuuv":
        return [t, u, u, v, zero]
    if name == "th-uv":
        return [t, zero - HALF, u, v, zero]
    if name == "vu-ht":
        return [v, u, zero - HALF, t, zero]
    if name == "th-uh-v":
        return [t, zero - HALF, u, zero - HALF, v]
    raise AssertionError(name)


# (base formula, base word, segment pattern, uses the backwards transform)
_FAMILIES = (
    (_lsl, (_L, _S, _L, _S, _S), "tuv", False),
    (_lsr, (_L, _S, _R, _S, _S), "tuv", False),
    (_lrl, (_L, _R, _L, _S, _S), "tuv", False),
    (_lrl, (_L, _R, _L, _S, _S), "vut", True),
    (_lrlr_a, (_L, _R, _L, _R, _S), "tu-uv", False),
    (_lrlr_b, (_L, _R, _L, _R, _S), "tuuv", False),
    (_lrsl, (_L, _R, _S, _L, _S), "th-uv", False),
    (_lrsr, (_L, _R, _S, _R, _S), "th-uv", False),
    (_lrsl, (_L, _S, _R, _L, _S), "vu-ht", True),
    (_lrsr, (_R, _S, _R, _L, _S), "vu-ht", True),
    (_lrslr, (_L, _R, _S, _L, _R), "th-uh-v", False),
)

# Candidate table: for each of the 44 words, its segment kinds (44, 5).
WORDS = np.array([[k * refl for k in word]
                  for _, word, _, _ in _FAMILIES
                  for _, refl in ((1, 1), (-1, 1), (1, -1), (-1, -1))], dtype=np.int8)
N_WORDS = len(WORDS)


# (x, y, phi, segment sign) of the four symmetries of each family: identity, time-flip,
# reflection and both; every family is evaluated on all four at once (arrays over the last axis).
_SYMMETRIES = np.array([(1, 1, 1, 1), (-1, 1, -1, -1), (1, -1, -1, 1), (-1, -1, 1, -1)], np.float64)


def candidates(x, y, phi, xp=np, eps: float = 1e-6):
    """All 44 Reeds-Shepp words from the origin (heading 0) to (x, y, phi), unit turning radius.

    Args:
      x, y, phi: (...) target pose in the start frame, normalised by the turning radius.
      xp: numpy or jax.numpy.
      eps: tolerance on the sign conditions (use ~1e-4 in float32).

    Returns:
      valid (..., 44) bool and segments (..., 44, 5): signed segment lengths (negative =
      reverse), in units of the turning radius; segment kinds are `WORDS`.
    """
    x, y, phi = (xp.asarray(v)[..., None] for v in (x, y, phi))
    sx, sy, sphi, sign = (_SYMMETRIES[:, i] for i in range(4))
    valids, segs = [], []
    for fn, _, pattern, backwards in _FAMILIES:
        if backwards:
            bx = x * xp.cos(phi) + y * xp.sin(phi)
            by = x * xp.sin(phi) - y * xp.cos(phi)
        else:
            bx, by = x, y
        ok, t, u, v = fn(xp, sx * bx, sy * by, sphi * phi, eps)             # (..., 4) each
        zero = xp.zeros_like(t)
        valids.append(ok)
        segs.append(xp.stack(_pattern(pattern, t, u, v, zero), axis=-1) * sign[:, None])
    return xp.concatenate(valids, axis=-1), xp.concatenate(segs, axis=-2)


def relative(start, goal, xp=np):
    """Goal expressed in the frame of start: (..., 3) each -> x, y, phi."""
    dx, dy = goal[..., 0] - start[..., 0], goal[..., 1] - start[..., 1]
    c, s = xp.cos(start[..., 2]), xp.sin(start[..., 2])
    return c * dx + s * dy, -s * dx + c * dy, goal[..., 2] - start[..., 2]


def length_m(start, goal, turn_radius_m: float, xp=np, eps: float = 1e-6):
    """Shortest Reeds-Shepp length [m] between (..., 3) poses."""
    x, y, phi = relative(start, goal, xp)
    valid, seg = candidates(x / turn_radius_m, y / turn_radius_m, phi, xp, eps)
    total = xp.sum(xp.abs(seg), axis=-1)
    return xp.min(xp.where(valid, total, xp.inf), axis=-1) * turn_radius_m


def shortest_paths(start, goal, turn_radius_m: float, max_paths: int = 3):
    """The `max_paths` shortest valid words from start to goal (one query, float64).

    Returns:
      list of (segments_m (5,) signed lengths [m], kinds (5,)) ordered by length.
    """
    x, y, phi = relative(np.asarray(start, np.float64), np.asarray(goal, np.float64))
    with np.errstate(invalid="ignore", divide="ignore"):
        valid, seg = candidates(x / turn_radius_m, y / turn_radius_m, phi)
    return best_words(valid, seg, turn_radius_m, max_paths)


def best_words(valid, seg, turn_radius_m: float, max_paths: int = 3):
    """Pick the `max_paths` shortest distinct valid words from `candidates` output (44,), (44, 5)."""
    valid = np.asarray(valid, bool)
    seg = np.asarray(seg, np.float64)
    total = np.where(valid, np.abs(seg).sum(-1), np.inf)
    order = np.argsort(total, kind="stable")
    out, seen = [], set()
    for i in order:
        if not np.isfinite(total[i]) or len(out) >= max_paths:
            break
        segm = seg[i] * turn_radius_m
        key = (tuple(WORDS[i]), tuple(np.round(segm, 4)))
        if key in seen:
            continue
        seen.add(key)
        out.append((segm, WORDS[i].copy()))
    return out


def sample_path(start, segments_m, kinds, turn_radius_m: float, step_m: float = 0.1):
    """Dense poses along a word, exact arcs, spacing <= step_m (one vectorised pass).

    Returns:
      poses (N, 3) excluding the start pose, directions (N,) +-1, steer kinds (N,) of the
      segment each pose lies on.
    """
    seg = np.asarray(segments_m, np.float64)
    kinds = np.asarray(kinds)
    keep = np.abs(seg) >= 1e-4           # shorter ones are numerical noise (analytic.MIN_SEGMENT_M)
    seg, kinds = seg[keep], kinds[keep]
    if len(seg) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    n = np.maximum(1, np.ceil(np.abs(seg) / step_m - 1e-9)).astype(int)
    # pose at the start of every segment
    x, y, th = (float(v) for v in start)
    starts = []
    for length, k in zip(seg, kinds):
        starts.append((x, y, th))
        if k == 0:
            x, y = x + length * math.cos(th), y + length * math.sin(th)
        else:
            kap = k / turn_radius_m
            th2 = th + length * kap
            x, y = x + (math.sin(th2) - math.sin(th)) / kap, y - (math.cos(th2) - math.cos(th)) / kap
            th = th2
    which = np.repeat(np.arange(len(seg)), n)
    frac = np.concatenate([np.arange(1, m + 1) / m for m in n])
    s_arc = frac * seg[which]                                    # signed arc within the segment
    st = np.asarray(starts)[which]
    k = kinds[which].astype(np.float64)
    kap = k / turn_radius_m
    curved = k != 0
    safe = np.where(curved, kap, 1.0)
    ths = st[:, 2] + s_arc * kap
    xs = np.where(curved, st[:, 0] + (np.sin(ths) - np.sin(st[:, 2])) / safe, st[:, 0] + s_arc * np.cos(st[:, 2]))
    ys = np.where(curved, st[:, 1] - (np.cos(ths) - np.cos(st[:, 2])) / safe, st[:, 1] + s_arc * np.sin(st[:, 2]))
    return np.stack([xs, ys, ths], -1), np.where(seg[which] > 0, 1.0, -1.0), kinds[which]
