"""CPU thread defaults: how pcdet_sot keeps a busy machine from collapsing its tracking speed.

PyTorch's CPU build runs its intra-op threads on GNU OpenMP. By default an OpenMP thread that
waits at the end of a parallel region keeps spinning on its core; when another process wants
that core, every operation of a many-small-ops network waits for a descheduled spinner, and a
frame that takes tens of milliseconds takes a second (docs/benchmarks.md, "Small-model speed:
a busy core"). With ``OMP_WAIT_POLICY=PASSIVE`` waiting threads sleep instead.

``import pcdet_sot`` sets ``OMP_WAIT_POLICY=PASSIVE`` when it is not set and torch is not loaded
yet (OpenMP reads it once, when torch loads its runtime); the tools import pcdet_sot first for
that reason. To override: set ``OMP_WAIT_POLICY`` (``ACTIVE`` spins) before Python starts, and
the thread counts with ``OMP_NUM_THREADS`` (torch intra-op; torch's default: the physical
cores), ``NUMBA_NUM_THREADS`` (the parallel box IoU) and the dataloader's ``--workers``.
"""
import os
import sys

WAIT_POLICY = 'OMP_WAIT_POLICY'
DEFAULT_WAIT_POLICY = 'PASSIVE'


def set_default_wait_policy():
    """``OMP_WAIT_POLICY=PASSIVE`` unless set; returns the policy torch runs with, or None when
    torch was loaded before (then the policy is whatever it read: unknown here)."""
    if 'torch' in sys.modules:
        return None
    return os.environ.setdefault(WAIT_POLICY, DEFAULT_WAIT_POLICY)


def available_cores():
    """Cores this process may run on (its CPU affinity), not the machine's count."""
    return len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count() or 1


def default_workers():
    """Dataloader workers per training process (``tools/train.py --workers``): the cores left
    after two for the network, at least 1 and at most 4; 0 on a 1-core machine. On 2 cores the
    worker shares them with the step and still keeps it fed (docs/benchmarks.md, "Training
    speed", times this default against no worker and one worker more)."""
    cores = available_cores()
    return min(4, max(cores - 2, 1)) if cores >= 2 else 0


def thread_settings():
    """What the CPU work runs with, for benchmark stamps: torch threads, the wait policy, numba threads."""
    import torch

    from .heap import freed_memory_kept

    return dict(torch_threads=torch.get_num_threads(), wait_policy=os.environ.get(WAIT_POLICY, 'unset (spin)'),
                numba_threads=os.environ.get('NUMBA_NUM_THREADS', 'default'), cores=available_cores(),
                freed_memory_kept=freed_memory_kept())
