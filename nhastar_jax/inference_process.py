"""A query's inference in a process of its own (GuidanceConfig.inference "process").

Why a process and not a thread: XLA:CPU runs one process's computations one after another.
In one process, an inference on a worker thread pinned to the spare core does not run beside
the search's jitted calls; it runs between them. Measured on this 2-core machine (paper lot,
search pinned, `out/s28` probes):
* a 0.67 ms conventional plan takes 2.76 ms while the worker thread keeps running the network;
* a pure-Python loop on the search's thread is not slowed at all, so the GIL is not the cause;
* moving XLA's intra-op thread to the spare core slows the search (5.4 -> 7.1 ms), because its
  own calls use that thread too;
* two virtual CPU devices do not help either.

A second process has its own XLA runtime on its own core. So the network can run while the
search builds its heuristic map and tries the start's analytic shot (`search.plan` awaits the
map only at its first pruning expansion). Here it does not pay (docs/experiments.md, the paper's lot:
`scripts/compare_inference.py --modes inline process`, 60 paper validation-stream lots: time
ratio 1.516 against 1.396 inline, the same expansions). The overlap it buys is ~0.6 ms, the
heuristic map and the start's shot. A query that reaches a core that went idle takes ~1 ms
longer (3.1 -> 4.1 ms). Spinning the child on its pipe instead of blocking cut that to
3.6 ms and still lost (1.521 against 1.357). It is kept for machines where the spare cores
are idle and the work before the first pruning expansion is long; it is tested and off by
default.

The query's data goes through shared memory: the obstacle raster in (H x W bytes) and the map
out (H x W float32). A pipe carries the small messages. The child pins itself to the cores
`runtime.pin_search` left free before its JAX backend starts. It builds the same jitted
sampler and arrows as `Guide` (`inference.make_sampler`, `inference.make_arrows`), from the
same test-time weights. So its map is the Guide's map, which a test checks.
"""
from __future__ import annotations

import concurrent.futures
import multiprocessing as mp
import os
import weakref
from multiprocessing import shared_memory

import numpy as np

_READY_TIMEOUT_S = 300.0


class InferenceProcessError(RuntimeError):
    """The inference process failed to start or to answer a query. Scripts report it in one
    line that names the config field that chose the process (`cli.run_main`, exit code 2)."""

    def __init__(self, msg: str):
        super().__init__(f"guidance: field 'inference' is 'process', and {msg} (set it to 'inline' to run "
                         f"the network on the search's thread)")


def _serve(conn, model_config, weights, num_samples, temperature, shape_hw, shm_in, shm_out, cores,
           mirror=False) -> None:
    """The child: pin, build and warm the sampler, then answer queries until told to stop."""
    if cores:
        os.sched_setaffinity(0, set(cores))          # before the JAX backend starts
    try:
        import jax
        import jax.numpy as jnp

        from nhastar_jax import inference
        h, w = shape_hw
        inp = shared_memory.SharedMemory(name=shm_in)
        out = shared_memory.SharedMemory(name=shm_out)
        raster = np.ndarray((h, w), np.uint8, buffer=inp.buf)
        dmap = np.ndarray((h, w), np.float32, buffer=out.buf)
        weights = jax.device_put(weights)
        sample = inference.make_sampler(model_config, num_samples, temperature, mirror)
        arrows = {}
        np.asarray(sample(weights, jnp.zeros((h, w), jnp.uint8), inference.query_key(0)))
        conn.send(("ready", os.getpid()))
    except BaseException as e:                        # said to the parent, which raises it
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    while True:
        msg = conn.recv()
        if msg is None:
            break
        seq, resolution_m, poses, seed, is_image = msg
        try:
            cond = jax.device_put(raster)
            if not is_image:
                if resolution_m not in arrows:
                    arrows[resolution_m] = inference.make_arrows(resolution_m)
                cond = arrows[resolution_m](cond, *(np.asarray(p, np.float32) for p in poses))
            dmap[...] = np.asarray(sample(weights, cond, inference.query_key(int(seed))))
            conn.send(("ok", seq))
        except Exception as e:
            conn.send(("error", f"{type(e).__name__}: {e}"))
    inp.close()
    out.close()


class ProcessMap(concurrent.futures.Future):
    """The map of one query to an `InferenceProcess`: `done` polls the pipe, `result` waits."""

    def __init__(self, owner: "InferenceProcess", seq: int):
        super().__init__()
        self._owner, self._seq = owner, seq

    def done(self) -> bool:
        if not super().done() and self._owner._poll():
            self._owner._collect()
        return super().done()

    def result(self, timeout=None):
        if not super().done():
            self._owner._collect()
        return super().result(timeout)


class InferenceProcess:
    """A spawned process that makes distribution maps for one model, one query at a time."""

    def __init__(self, model_config, weights: dict, num_samples: int, temperature: float, cores=None,
                 mirror: bool = False):
        h, w = model_config.height, model_config.width
        self.shape_hw = (h, w)
        self._in = shared_memory.SharedMemory(create=True, size=h * w)
        self._out = shared_memory.SharedMemory(create=True, size=h * w * 4)
        self._raster = np.ndarray((h, w), np.uint8, buffer=self._in.buf)
        self._map = np.ndarray((h, w), np.float32, buffer=self._out.buf)
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, name="nhastar-inference", daemon=True,
                                 args=(child, model_config, weights, num_samples, temperature, (h, w),
                                       self._in.name, self._out.name, cores, mirror))
        self._finalizer = weakref.finalize(self, _shutdown, self._conn, self._proc, self._in, self._out)
        self._proc.start()
        child.close()
        self._seq = 0
        self._pending: ProcessMap | None = None
        if not self._conn.poll(_READY_TIMEOUT_S):
            self.close()
            raise InferenceProcessError(f"the inference process did not start within {_READY_TIMEOUT_S:g} s")
        msg = self._recv()
        if msg[0] != "ready":
            self.close()
            raise InferenceProcessError(f"the inference process failed to start: {msg[1]}")
        self.pid = msg[1]

    def submit(self, raster: np.ndarray, poses, resolution_m: float, seed: int, is_image: bool = False) -> ProcessMap:
        """Start a query: (H, W) obstacle raster (or, with `is_image`, the condition image) and
        the (start, goal, origin) poses; returns its map's future."""
        if self._pending is not None:                 # one query at a time: take the last one's map
            self._pending.result()
        self._raster[...] = raster
        self._seq += 1
        self._conn.send((self._seq, float(resolution_m), tuple(np.asarray(p, np.float64).tolist() for p in poses),
                         int(seed), bool(is_image)))
        self._pending = ProcessMap(self, self._seq)
        return self._pending

    def _poll(self) -> bool:
        return self._conn.poll()

    def _recv(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError) as e:
            raise InferenceProcessError(f"the inference process ended (exit code {self._proc.exitcode})") from e

    def _collect(self) -> None:
        fut, self._pending = self._pending, None
        if fut is None:
            return
        try:
            msg = self._recv()
            if msg[0] != "ok":
                raise InferenceProcessError(f"the inference process failed a query: {msg[1]}")
            fut.set_result(self._map.copy())
        except BaseException as e:
            fut.set_exception(e)

    def close(self) -> None:
        self._finalizer()


def _shutdown(conn, proc, shm_in, shm_out) -> None:
    try:
        conn.send(None)
    except (OSError, ValueError):
        pass
    if proc.pid is not None:                          # it was started
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
    conn.close()
    for shm in (shm_in, shm_out):
        shm.close()
        try:
            shm.unlink()
        except FileNotFoundError:
            pass
