"""Large CPU tensors without a page fault per page on every allocation.

glibc's ``malloc`` serves a block past its mmap threshold (at most 32 MiB) with a fresh
``mmap`` and hands it back with ``munmap`` when freed, so every large tensor of every call
starts as untouched pages, and the first write of each 4 KiB page is a page fault. A batch of
many objects (``track_batch``), whose VFE tensors run to tens of MiB, then spends most of its
time in the kernel (docs/benchmarks.md, "track_batch"). :func:`keep_freed_memory` tells malloc
to serve every block from its heap and keep freed memory for the next call: the process then
holds its peak memory instead of returning it between calls.

Threads that start later share that one heap (one malloc arena): a thread's own arena grows
in heaps of at most 64 MiB that glibc unmaps as soon as they are empty, whatever the trim
threshold, so without it the chunk threads of ``TEST.FAST_PATH.BATCH_THREADS`` fault in fresh
pages for their large tensors on every step (tests/test_heap.py shows the unmapping).

The C library reads these settings at run time (``mallopt``); the environment variables
``MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=<bytes> MALLOC_ARENA_MAX=1`` set before Python starts do the same.
"""
import ctypes
import ctypes.util
import platform

M_TRIM_THRESHOLD = -1   # glibc's malloc.h
M_MMAP_MAX = -4
M_ARENA_MAX = -8
TRIM_THRESHOLD = 2 ** 31 - 1   # bytes free at the top of the heap before malloc gives any back (mallopt's int maximum)

_STATE = {'kept': False}


def _glibc():
    if platform.system() != 'Linux' or platform.libc_ver()[0] != 'glibc':
        return None
    return ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')


def keep_freed_memory():
    """Serve every allocation from malloc's heap, keep freed memory and let threads started from
    now on share that heap (process-wide, once).
    Returns True when the setting is in force, False where the C library is not glibc (the
    allocator is then left as it is)."""
    if _STATE['kept']:
        return True
    libc = _glibc()
    if libc is None:
        return False
    for option, value in ((M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_ARENA_MAX, 1)):
        if libc.mallopt(ctypes.c_int(option), ctypes.c_int(value)) != 1:
            raise OSError(f'mallopt({option}, {value}) failed: glibc refused the malloc setting')
    _STATE['kept'] = True
    return True


def freed_memory_kept():
    """Whether :func:`keep_freed_memory` is in force in this process (for benchmark stamps)."""
    return _STATE['kept']
