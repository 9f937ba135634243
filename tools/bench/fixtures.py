"""What the small-model benchmarks measure on: the shipped small configs and checkpoints, the real
scan and its objects, the longest synthetic test tracklets, a tracker around a runner, PVTv2's
spatial reduction in its old form, and a model after a short training. bench_speed, bench_train,
bench_contention and bench_fusion import these from here and not from each other.
"""
import contextlib
import copy
from pathlib import Path

import torch

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file
from pcdet_sot.datasets import build_dataloader, load_data_to_device
from pcdet_sot.datasets.processor import data_info_from_config
from pcdet_sot.models import build_network
from pcdet_sot.models.backbones_2d import pvt_v2
from pcdet_sot.tracking.builder import build_processor
from pcdet_sot.tracking.online_tracker import OnlineTracker
from pcdet_sot.train_utils import build_optimizer

from tool_utils import KITTI_TRAINING
from tracker_timing import frame_objects

SMALL = {'PillarTrack small Car': ('cfgs/synthetic_models/pillartrack_small_car.yaml',
                                   'checkpoints/synthetic/pillartrack_small_car.pth'),
         'PillarTrack small Ped': ('cfgs/synthetic_models/pillartrack_small_ped.yaml',
                                   'checkpoints/synthetic/pillartrack_small_ped.pth'),
         'SMAT small Car': ('cfgs/synthetic_models/smat_small_car.yaml', None)}
CAR_CFG, CAR_CKPT = SMALL['PillarTrack small Car']
SCAN = 'the real KITTI scan 0000/000000 (../shared/data)'
SYNTHETIC_DATA = ROOT_DIR / 'data' / 'synthetic_kitti'


@contextlib.contextmanager
def conv_spatial_reduction():
    """PVTv2's spatial reduction as the convolution module itself (the form before patch_conv)."""
    saved = pvt_v2.patch_conv
    pvt_v2.patch_conv = lambda fmap, conv: conv(fmap).flatten(2).transpose(1, 2)
    try:
        yield
    finally:
        pvt_v2.patch_conv = saved


def real_scan(cfg):
    """The real scan 0000/000000, its labelled objects' boxes and class names."""
    return frame_objects(KITTI_TRAINING, cfg.DATA_CONFIG, '0000', 0)


def tracker_of(cfg, model, runner):
    return OnlineTracker(model, build_processor(cfg.DATA_CONFIG), runner=runner)


def synthetic_tracklets(count, data_path, cfg_file=CAR_CFG):
    """The ``count`` longest test tracklets of ``cfg_file``'s class in the synthetic data under
    ``data_path`` (its test sequences made when absent): ``(scans, first box)`` each."""
    from make_synthetic import ensure_sequences, split_sequences
    from pcdet_sot.utils.common_utils import create_logger

    ensure_sequences(data_path, split_sequences(cfg_file, 'test'), 100, create_logger())
    cfg = cfg_from_yaml_file(cfg_file)
    cfg.DATA_CONFIG.DATA_PATH = str(Path(data_path) / 'training')
    test_set = build_dataloader(cfg.DATA_CONFIG, 1, False, training=False)[0]
    chosen = sorted(test_set.tracklets, key=len, reverse=True)[:count]
    return [([test_set.frame_dataset.get_points(t.seq, f) for f in t.frames], t.boxes[0]) for t in chosen]


def loader(cfg, workers, batch_size):
    """Training pairs of the synthetic test sequences (a pair's work does not depend on the split)."""
    cfg = copy.deepcopy(cfg)
    cfg.DATA_CONFIG.DATA_PATH = str(SYNTHETIC_DATA / 'training')
    return build_dataloader(cfg.DATA_CONFIG, batch_size, False, workers=workers, training=True, split='test',
                            seed=0)[1]


def train_step(model, optimizer, batch):
    """One iteration on ``batch`` (a collated batch_dict; its arrays become tensors in place)."""
    batch = load_data_to_device(batch, torch.device('cpu'))
    optimizer.zero_grad(set_to_none=True)
    loss, _, _ = model(batch)
    loss.backward()
    optimizer.step()


def new_model(cfg):
    torch.manual_seed(0)
    model = build_network(cfg.MODEL, data_info_from_config(cfg.DATA_CONFIG)).train()
    return model, build_optimizer(model, cfg.OPTIMIZATION)


def short_trained_model(cfg, iters):
    """The small model after ``iters`` training iterations from seed 0 (batch of the config, pairs of
    the synthetic test sequences, as :func:`loader` draws them), denormals not flushed as in a
    training process: the checkpoint of a user's first short epoch."""
    torch.set_flush_denormal(False)
    model, optimizer = new_model(cfg)
    batches = iter(loader(cfg, 0, int(cfg.OPTIMIZATION.BATCH_SIZE_PER_GPU)))
    for _ in range(iters):
        train_step(model, optimizer, next(batches))
    return model.eval()
