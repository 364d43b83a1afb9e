"""Where the search runs, and the device constants its small calls reuse.

The search makes one tiny jitted call per expanded node and waits for it. On a multi-core CPU,
XLA sizes its intra-op thread pool from the cores the process may use when its CPU backend
starts, and it splits even these tiny computations across that pool: the hand-offs between
cores then cost more than the work (measured on this 2-core machine, 40 validation lots of the
paper's lot: median conventional plan 11.6 ms, 4.1k expansions/s unpinned; 7.3 ms, 7.0k
expansions/s with the process on one core when JAX started). Setting the affinity after the
backend started changes nothing (the pool is already sized), so `pin_search` must run first.
Scripts that plan call it first; training does not (its large convolutions do use the pool).
Set NHASTAR_PIN=0 to leave the affinity alone; the library never pins on import.

`use_sync_dispatch` turns off JAX's asynchronous CPU dispatch, which halves a tiny call's
latency (measured: ~90 us -> ~45 us per expansion call); map building (`problem.prepare`) and
the scripts call it before JAX starts.

`device_f32` is the other half of a small call's cost: a device constant made once per value
instead of once per plan (making one costs ~30-45 us of dispatch).
"""
from __future__ import annotations

import functools
import os

_state = {"search": None}


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):      # an unknown JAX: assume the worst
        return True


def _why_not(allowed: list[int]) -> str | None:
    """Why this process cannot pin now (None: it can)."""
    if os.environ.get("NHASTAR_PIN", "1") == "0":
        return "NHASTAR_PIN=0"
    if len(allowed) < 2:
        return "one core"
    if _backend_started():
        return "JAX's CPU backend had already started"
    return None


def _allowed() -> list[int]:
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_setaffinity") else []


def pin_search(core: int | None = None) -> str:
    """Put the calling thread (and the threads it starts, XLA's included) on one core.

    Call it before the first JAX computation. `core` defaults to the lowest core the process
    may use. Returns what happened, in words (scripts print nothing on success).
    """
    use_sync_dispatch()                   # also a setting JAX reads when it starts
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no CPU affinity on this platform)"
    if _state["search"] is not None:
        return f"already pinned: search on core {_state['search']}"
    allowed = _allowed()
    why = _why_not(allowed)
    if why:
        return f"not pinned ({why})"
    core = allowed[0] if core is None else core
    if core not in allowed:
        raise ValueError(f"core {core} is not one of the process's cores {allowed}")
    os.sched_setaffinity(0, {core})
    _state["search"] = core
    return f"search on core {core}"


def pin_worker(index: int) -> None:
    """Pin a worker process of a pool to core `index` mod the cores it may use, before it
    imports JAX (dataset generation: each worker plans alone on its core)."""
    allowed = _allowed()
    if allowed and _why_not(allowed) is None:
        os.sched_setaffinity(0, {allowed[index % len(allowed)]})


def use_sync_dispatch() -> bool:
    """Synchronous CPU dispatch for the search's tiny calls (see the module docstring). JAX
    reads the setting when its CPU backend starts, so this acts only before that: `problem.prepare`
    and the scripts call it first. NHASTAR_KEEP_ASYNC_DISPATCH=1 leaves JAX's setting alone.
    Returns whether dispatch is synchronous from here on."""
    import jax
    if os.environ.get("NHASTAR_KEEP_ASYNC_DISPATCH"):
        return False
    if not _backend_started():
        jax.config.update("jax_cpu_enable_async_dispatch", False)
        _state["sync"] = True
    return _state.get("sync", False)


def warn_if_async() -> None:
    """Warn once if the search runs with JAX's asynchronous CPU dispatch (it started before
    `use_sync_dispatch`): each per-node call then takes ~1.4x as long."""
    if _state.get("warned") or os.environ.get("NHASTAR_KEEP_ASYNC_DISPATCH"):
        return
    import jax
    if jax.config.read("jax_cpu_enable_async_dispatch"):
        import warnings
        _state["warned"] = True
        warnings.warn("nhastar_jax: JAX's asynchronous CPU dispatch is on, so the search's per-node calls run "
                      "~1.4x slower; call nhastar_jax.runtime.use_sync_dispatch() before any JAX work",
                      RuntimeWarning, stacklevel=3)


@functools.lru_cache(maxsize=4096)
def device_f32(*values: float):
    """A float32 device scalar (one value) or vector, made once per distinct tuple of values;
    a plan needs about twenty (weights, knobs, the goal, the heuristic map's origin)."""
    import jax.numpy as jnp
    return jnp.float32(values[0]) if len(values) == 1 else jnp.asarray(values, jnp.float32)


def apart(pred, compute, otherwise):
    """`compute()` as a computation of its own: `jax.lax.cond(pred, compute, otherwise)`.

    XLA:CPU fuses element-wise work into the reduction or gather that consumes it, and such a
    fused loop is not vectorised: the collision check's pixel indices cost ~7 ns a point there.
    A conditional is a fusion boundary, so inside one the same work is a vectorised loop of its
    own (2-3x faster on a `complex` node: docs/experiments.md, Benchmarks). `pred` must be traced (a constant
    one is folded away, and the boundary with it) and, where this runs under vmap, unbatched,
    or the conditional becomes a select; `otherwise()` must give what the caller would compute
    when `pred` is False.
    """
    import jax
    return jax.lax.cond(pred, compute, otherwise)
