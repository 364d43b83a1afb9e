"""nhastar_jax: Neural Hybrid A* for autonomous parking, in JAX.

Importing the package changes no global state: the planner turns off JAX's asynchronous CPU
dispatch when it plans (`nhastar_jax.runtime.use_sync_dispatch`).
"""
__version__ = "0.1.0"
