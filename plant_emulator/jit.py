"""What numba's on-disk cache did for the kernels of some modules (``@njit(cache=True)``).

A node that loads its kernels from the cache starts in seconds; one that compiles them takes
about a minute more on this machine and far longer under qemu TCG, which is why `bench vm`
pre-warms the cache on the host. The nodes report these counts, so a test (and a user) can see
that nothing was compiled at start-up.
"""

from __future__ import annotations

from types import ModuleType

from numba.core.registry import CPUDispatcher


def cache_stats(*modules: ModuleType) -> dict[str, int]:
    """``jit_cache_hits`` / ``jit_cache_misses``: signatures of the modules' own kernels loaded
    from / compiled past numba's cache so far in this process (inlined helpers never count)."""
    hits = misses = 0
    for module in modules:
        for obj in vars(module).values():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == module.__name__:
                hits += sum(obj.stats.cache_hits.values())
                misses += sum(obj.stats.cache_misses.values())
    return {"jit_cache_hits": hits, "jit_cache_misses": misses}
