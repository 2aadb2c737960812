"""Memory for the codes a recorded run writes, recycled from captures nobody holds any more.

A recorded second at 500 kHz is three int16 arrays of 500 000 codes, 3 MB. Fresh memory costs
a page fault per 4 KiB page the first time the kernel writes it: about 0.9 ms per recorded
second on this project's machine, a fifth of the run. glibc hands freed memory of that size
back to the next request only after a process has allocated it a few times, so the first runs
of every process (and of every emulated board) paid the faults again.

:func:`code_arrays` takes the three arrays from one buffer (an anonymous memory mapping,
advised for transparent huge pages where the system offers them: 0.3 ms instead of 0.9 ms
the first time), and when the last array or view of that buffer is gone (the capture was
dropped) the buffer goes back to a small pool, from which the next record of the same size
takes it without a fault. A buffer is reused only after every array on it has died, so two
live captures never share memory. The pool is bounded (:data:`POOL_BYTES`); what does not
fit is unmapped.
"""

from __future__ import annotations

import mmap
import threading
import weakref

import numpy as np

__all__ = ["POOL_BYTES", "code_arrays", "pooled_bytes"]

#: most bytes the pool keeps for later records (idle buffers beyond it are unmapped)
POOL_BYTES = 64 << 20
#: records smaller than this come from ``np.empty`` (the allocator reuses those itself)
MIN_BYTES = 256 << 10

_lock = threading.Lock()
_pool: list[mmap.mmap] = []


def pooled_bytes() -> int:
    """Bytes held by idle buffers in the pool."""
    with _lock:
        return sum(len(b) for b in _pool)


def _give_back(buffer: mmap.mmap) -> None:
    # called while the last array is being deallocated, its export of the mapping not yet
    # released: a buffer left out is unmapped when that reference goes, not closed here
    with _lock:
        if sum(len(b) for b in _pool) + len(buffer) <= POOL_BYTES:
            _pool.append(buffer)


def _take(nbytes: int) -> mmap.mmap:
    with _lock:
        for i, b in enumerate(_pool):
            if len(b) == nbytes:
                return _pool.pop(i)
    buffer = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    if nbytes >= 2 << 20 and hasattr(mmap, "MADV_HUGEPAGE"):
        buffer.madvise(mmap.MADV_HUGEPAGE)
    return buffer


def code_arrays(n: int, count: int = 3) -> tuple[np.ndarray, ...]:
    """``count`` int16 arrays of ``n`` samples each, writable and C-contiguous, contents
    undefined (a recycled buffer holds an earlier capture's codes).

    Parameters
    ----------
    n : int
        Samples per array (>= 0).
    count : int
        Number of arrays.
    """
    nbytes = 2 * n * count
    if nbytes < MIN_BYTES or not hasattr(mmap, "MAP_ANONYMOUS"):
        return tuple(np.empty(n, np.int16) for _ in range(count))
    buffer = _take(nbytes)
    # the arrays are views of ``block``, whose base is the mapping: ``block`` dies when the
    # last of them (or of any view of them) does, and only then is the mapping given back
    block = np.frombuffer(buffer, np.int16)
    weakref.finalize(block, _give_back, buffer).atexit = False
    return tuple(block[i * n:(i + 1) * n] for i in range(count))
