"""nhastar_jax: Neural Hybrid A* for autonomous parking, in JAX.

Importing the package turns off JAX's asynchronous CPU dispatch: the search makes one tiny
jitted call per expanded node and waits for its result, and synchronous dispatch halves that
call's latency on the CPU (measured: ~90 us -> ~45 us per expansion call). Set
NHASTAR_KEEP_ASYNC_DISPATCH=1 to leave JAX's setting alone.
"""
import os as _os

import jax as _jax

if not _os.environ.get("NHASTAR_KEEP_ASYNC_DISPATCH"):
    _jax.config.update("jax_cpu_enable_async_dispatch", False)

__version__ = "0.1.0"
