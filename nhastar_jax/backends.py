"""Where dataset generation runs: local processes (one core each) or Ray tasks. Both run the
same unit of work (`dataset.write_chunk`), so the merged file is the same byte for byte
either way (`dataset.generate`)."""
from __future__ import annotations

RAY_INSTALL = "pip install -e '.[cluster]'"


import functools

from nhastar_jax.data import DatasetError


def _call(fn, args) -> int:
    return fn(*args)


def pin_pool_worker(counter) -> None:
    """Pool initializer: worker i plans on core i (mod the cores), before it starts JAX."""
    from nhastar_jax import runtime
    with counter.get_lock():
        index, counter.value = counter.value, counter.value + 1
    runtime.pin_worker(index)



def run_local(fn, jobs: list, workers: int, pin: bool, done) -> None:
    """`fn(*job)` for each job (a chunk: `dataset.write_chunk`), in this process (one worker) or
    a spawned pool; `done(n)` as each finishes."""
    if workers == 1 or len(jobs) <= 1:
        if pin:
            from nhastar_jax import runtime
            runtime.pin_search()
        for j in jobs:
            done(fn(*j))
        return
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    init = dict(initializer=pin_pool_worker, initargs=(ctx.Value("i", 0),)) if pin else {}
    with ctx.Pool(workers, **init) as pool:
        for n in pool.imap_unordered(functools.partial(_call, fn), jobs):
            done(n)


def import_ray():
    try:
        import ray
    except ImportError as e:
        raise DatasetError(f"--backend ray needs Ray, an optional extra: {RAY_INSTALL}") from e
    return ray


def run_ray(fn, jobs: list, workers: int, address: str | None, done) -> None:
    """Each chunk a Ray task of one CPU; `done(n)` as each finishes (in completion order)."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        kw = {"address": address} if address else {"num_cpus": workers}
        try:
            ray.init(include_dashboard=False, log_to_driver=False, logging_level="ERROR", **kw)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise DatasetError(f"--ray-address {address}: cannot join a Ray cluster there "
                               f"({type(e).__name__})" if address else
                               f"cannot start a local Ray instance ({type(e).__name__}: {e})") from e
    try:
        task = ray.remote(num_cpus=1, max_retries=2)(fn)
        pending = [task.remote(*j) for j in jobs]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done(ray.get(ready[0]))
    finally:
        if started:
            ray.shutdown()
