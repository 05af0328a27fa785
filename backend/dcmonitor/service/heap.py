"""The garbage collector kept off the ingest path's latency.

CPython's full (generation 2) collection walks every container object the process
holds, and under ingest it ran every ~2 s, measured here (wrk, 1000 drives, one
process): a drive's state lives about a second, from one batch to the next, long enough
to be promoted past the young generations, and CPython starts a full collection once the
promoted objects reach a quarter of the old ones. Each took 70-115 ms and freed nothing
(the runtime's objects die by reference count, not in cycles), and the requests waiting
behind it made the p99 ack 90-200 ms against a median of 13 ms.

:func:`settle`, once the service has started, collects what start-up left, moves the rest
into the collector's permanent generation (``gc.freeze``: the modules, classes and
functions of FastAPI, pydantic, numba and numpy, and the drives loaded at start; those
objects are still freed when their last reference goes, only never walked again), and
lets a full collection come only every ``FULL_EVERY`` young-generation collections
(every 2-3 min under that load) instead of 10. Measured with it: p99 28 ms, median
unchanged. Garbage in reference cycles waits longer for its collection, a bounded
amount: ``FULL_EVERY`` x 10 x 700 allocations.
"""

from __future__ import annotations

import gc

#: Full collections only every this many generation-1 collections (CPython's default: 10).
FULL_EVERY = 1000


def settle() -> int:
    """Collect what start-up left behind, freeze the rest and space out the full
    collections (:data:`FULL_EVERY`); the number of objects now frozen."""
    young, middle, _ = gc.get_threshold()
    gc.set_threshold(young, middle, FULL_EVERY)
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
