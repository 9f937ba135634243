"""A batch of many samples run as a few chunks at once, one Python thread and one torch
intra-op thread per chunk (``TEST.FAST_PATH.BATCH_THREADS``).

The small models' operations are too small for two intra-op threads to share well: two half
batches on one thread each run faster than one batch on two threads (docs/benchmarks.md, many
objects per scan: *today* against *one chunk*). PyTorch releases the GIL inside its
operations, and the numba kernels of a chunk (crops, pillarization, point features, pillar
max) are compiled ``nogil``, so the chunks overlap but for their Python glue.

Thread state that PyTorch keeps per thread is set in each worker: one intra-op thread and,
when the runner flushes denormals, the flush mode (a CPU register of the thread). Setting a
worker's thread count also changes the count that threads created later start with; it is put
back to the caller's once the workers are up, so other threads are not left with one.
"""
import threading
from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np
import torch

MIN_CHUNK = 1   # samples per chunk at least: two objects already gain (docs/benchmarks.md, many objects)


def chunk_bounds(num, threads):
    """``[(start, stop), ...]`` of at most ``threads`` contiguous chunks of ``num`` samples, each
    of at least :data:`MIN_CHUNK` (one chunk: run on the caller's thread)."""
    count = max(1, min(threads, num // MIN_CHUNK))
    edges = np.linspace(0, num, count + 1).round().astype(int)
    return list(zip(edges[:-1].tolist(), edges[1:].tolist()))


class BatchThreads:
    """``threads`` worker threads, started on first use, each with one torch intra-op thread."""

    def __init__(self, threads, flush_denormal):
        if threads < 2:
            raise ValueError(f'BatchThreads needs 2 or more threads, got {threads}')
        self.threads, self.flush_denormal = threads, flush_denormal
        self._pool = None
        self._lock = threading.Lock()
        self._worker = threading.local()

    def _init_worker(self, ready):
        self._worker.active = True
        torch.get_num_threads()   # torch sets a thread's count on its first query: before ours, not after
        torch.set_num_threads(1)
        if self.flush_denormal:
            torch.set_flush_denormal(True)
        ready.wait()

    def _start(self):
        with self._lock:
            if self._pool is not None:
                return self._pool
            callers = torch.get_num_threads()
            ready = threading.Barrier(self.threads + 1, timeout=60)
            pool = ThreadPoolExecutor(self.threads, thread_name_prefix='pcdet_sot-batch',
                                      initializer=self._init_worker, initargs=(ready,))
            started = [pool.submit(int) for _ in range(self.threads)]   # one task each: every worker starts
            ready.wait()
            for future in started:
                future.result()
            torch.set_num_threads(callers)   # the start count of later threads, not only this one's
            self._pool = pool
            return pool

    def map(self, fn, num, *args):
        """``[fn(start, stop, *args) for each chunk of num]``, the chunks run at once; called from
        one of the workers (a chunk that maps again), it runs ``fn`` on the whole range there."""
        bounds = chunk_bounds(num, self.threads)
        if len(bounds) == 1 or getattr(self._worker, 'active', False):
            return [fn(0, num, *args)]
        pool = self._start()
        futures = [pool.submit(fn, start, stop, *args) for start, stop in bounds]
        wait(futures)   # every chunk ends before an error of one is raised
        return [future.result() for future in futures]

    def close(self):
        """Stop the workers (a later :meth:`map` starts new ones)."""
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown()
                self._pool = None
