"""Logging, seeding and torch.distributed helpers shared by the tools.

Distributed runs are started by ``torchrun`` (``--launcher pytorch``): it sets ``RANK``,
``LOCAL_RANK``, ``WORLD_SIZE``, ``MASTER_ADDR`` and ``MASTER_PORT``. The backend is nccl when
CUDA is available and gloo otherwise, so the same command works on a CPU-only machine.
"""
import datetime
import logging
import os
import random
import sys
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist


def create_logger(log_file=None, rank=0, log_level=logging.INFO, name='pcdet_sot'):
    """A logger that prints on rank 0 (and writes ``log_file`` there when given).

    Other ranks only log errors, so a multi-process run prints every message once.
    """
    logger = logging.getLogger(name)
    logger.setLevel(log_level if rank == 0 else logging.ERROR)
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
        handler.close()
    formatter = logging.Formatter('%(asctime)s  %(levelname)5s  %(message)s')
    console = logging.StreamHandler(sys.stdout)
    console.setFormatter(formatter)
    logger.addHandler(console)
    if log_file is not None and rank == 0:
        file_handler = logging.FileHandler(filename=str(log_file))
        file_handler.setFormatter(formatter)
        logger.addHandler(file_handler)
    logger.propagate = False
    return logger


def run_dir_of(cfg, extra_tag, output_root=None):
    """The run folder ``<output_root>/<EXP_GROUP_PATH>/<TAG>/<extra_tag>/`` of OpenPCDet
    (``output_root`` default: ``<repo>/output``)."""
    output_root = Path(output_root) if output_root else Path(cfg.ROOT_DIR) / 'output'
    return output_root / cfg.EXP_GROUP_PATH / cfg.TAG / extra_tag


def open_run_dir(cfg, extra_tag, log_name, output_root=None, subdirs=(), rank=0):
    """Open the run folder (:func:`run_dir_of`) of a training or evaluation.

    Rank 0 makes it with ``subdirs`` and the log's folder; every rank waits for that, then gets
    a logger writing ``<run>/<log_name>`` (``{}`` in it becomes the date-time), whose first
    line is the command line.

    Returns:
        ``(run folder, logger)``.
    """
    run_dir = run_dir_of(cfg, extra_tag, output_root)
    log_file = run_dir / log_name.format(datetime.datetime.now().strftime('%Y%m%d-%H%M%S'))
    if rank == 0:
        for folder in (log_file.parent, *(run_dir / d for d in subdirs)):
            folder.mkdir(parents=True, exist_ok=True)
    barrier()
    logger = create_logger(log_file, rank=rank)
    logger.info(f"command: {' '.join([sys.executable] + sys.argv)}")
    return run_dir, logger


def set_random_seed(seed, deterministic=True):
    """Seed python, numpy and torch; with ``deterministic`` also ask torch for fixed kernels."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.cuda.manual_seed_all(seed)
    if deterministic:
        torch.backends.cudnn.deterministic = True
        torch.backends.cudnn.benchmark = False


def get_dist_info():
    """``(rank, world_size)``; ``(0, 1)`` when torch.distributed is not initialised."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_dist():
    return get_dist_info()[1] > 1


def dist_backend():
    return 'nccl' if torch.cuda.is_available() else 'gloo'


def init_dist_pytorch(backend=None, timeout_minutes=30):
    """Initialise the default process group from torchrun's environment.

    Returns ``(world_size, local_rank)``. On CUDA machines the process is bound to GPU
    ``LOCAL_RANK``. Raises with the missing variable names when not started by torchrun.
    """
    import datetime

    missing = [k for k in ('RANK', 'WORLD_SIZE', 'LOCAL_RANK', 'MASTER_ADDR', 'MASTER_PORT')
               if k not in os.environ]
    if missing:
        raise RuntimeError(f"--launcher pytorch needs the environment torchrun sets; missing: "
                           f"{', '.join(missing)} (start with `torchrun --nproc_per_node N ...`)")
    backend = backend or dist_backend()
    local_rank = int(os.environ['LOCAL_RANK'])
    if backend == 'nccl':
        torch.cuda.set_device(local_rank % torch.cuda.device_count())
    if not dist.is_initialized():
        dist.init_process_group(backend=backend,
                                timeout=datetime.timedelta(minutes=timeout_minutes))
    return dist.get_world_size(), local_rank


def barrier():
    if is_dist():
        dist.barrier()


def all_gather_objects(obj):
    """Every rank's ``obj`` as a list indexed by rank (``[obj]`` when not distributed)."""
    rank, world_size = get_dist_info()
    if world_size == 1:
        return [obj]
    gathered = [None] * world_size
    dist.all_gather_object(gathered, obj)
    return gathered


def merge_results_dist(local_results, key):
    """Gather per-rank lists of results and merge them into one list, each item once.

    ``key(item)`` gives a unique, sortable identity (for example ``(tracklet_index, frame)``);
    the merged list is sorted by it, so it equals the single-process order regardless of how
    items were sharded. A key seen on two ranks raises, because it would count twice.
    """
    merged = {}
    for rank, part in enumerate(all_gather_objects(list(local_results))):
        for item in part:
            k = key(item)
            if k in merged:
                raise RuntimeError(f"result {k} was produced by more than one rank (rank {rank} "
                                   f"again); shards must not overlap")
            merged[k] = item
    return [merged[k] for k in sorted(merged)]


def shard_indices(num_items, rank, world_size):
    """Round-robin share of ``range(num_items)`` for ``rank``; shards are disjoint and cover all."""
    return list(range(rank, num_items, world_size))


class AverageMeter:
    """Running average of a scalar (losses, timings)."""

    def __init__(self):
        self.val = 0.0
        self.sum = 0.0
        self.count = 0

    def update(self, val, n=1):
        self.val = float(val)
        self.sum += float(val) * n
        self.count += n

    @property
    def avg(self):
        return self.sum / self.count if self.count else 0.0
