"""The bottom layer: what every other layer uses and nothing of ibrush's own beneath it.

* :mod:`.errors` -- :class:`~.errors.IbrushError` (the one user-facing error type) and the readers of user files;
* :mod:`.cache` -- atomic writes, the one in-memory cache (:func:`~.cache.bounded_cache`, :func:`~.cache.memoize`:
  bounded, locked, least recently used dropped first), the cache folder;
* :mod:`.threads` -- the BLAS-thread rule: the process's threadpoolctl controller and how many threads each part uses;
* :mod:`.store` -- the one content-addressed on-disk store (:class:`~.store.ContentStore`) and its hasher
  (:func:`~.store.content_key`): verified on load, bounded with least-recently-used eviction, any fsspec URL;
* :mod:`.budget` -- the memory budget (:class:`~.budget.MemoryBudgetError`);
* :mod:`.cancel` -- cancellable work: a deadline per action, the process's shutdown (:class:`~.cancel.Cancelled`);
* :mod:`.alloc` -- numpy's huge pages off when ibrush is imported;
* :mod:`.backend` -- Mitsuba / Dr.Jit start-up (:func:`~.backend.mitsuba`, :func:`~.backend.drjit`);
* :mod:`.tonemap` -- luminance, the Reinhard tone map and sRGB (paper eqs. 14-17);
* :mod:`.compat` -- the old module paths of ibrush 0.1, forwarded with a DeprecationWarning.
"""
import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=['alloc', 'backend', 'budget', 'cache', 'cancel', 'compat', 'errors', 'store', 'threads', 'tonemap'],
    submod_attrs={
        'errors': ['IbrushError'],
        'cache': ['atomic_write', 'atomic_path', 'bounded_cache', 'memoize', 'BoundedCache', 'cache_dir'],
        'store': ['ContentStore', 'content_key'],
        'budget': ['MemoryBudgetError'],
        'cancel': ['Cancelled'],
        'backend': ['mitsuba', 'drjit', 'variant'],
        'tonemap': ['ToneMap', 'luminance'],
    },
)
