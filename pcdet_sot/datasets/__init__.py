"""DATASET family: frame datasets by config ``DATASET`` name, and the dataloader builder."""
import torch
from torch.utils.data import DataLoader

from pcdet_sot.datasets.frame_dataset import FrameDataset
from pcdet_sot.datasets.kitti import KittiTrackingDataset
from pcdet_sot.datasets.nuscenes import NuScenesTrackingDataset  # imports nuscenes-devkit only when built
from pcdet_sot.datasets.openpcdet import OpenPCDetFrameDataset  # imports OpenPCDet only when built
from pcdet_sot.datasets.pair_sampling import build_sampler
from pcdet_sot.datasets.processor.pair import PairProcessor, load_data_to_device
from pcdet_sot.datasets.sot_dataset import SOTDatasetTemplate
from pcdet_sot.datasets.tracklets import Tracklet, build_tracklets
from pcdet_sot.registry import get_module

__all__ = {
    'KittiTrackingDataset': KittiTrackingDataset,
    'NuScenesTrackingDataset': NuScenesTrackingDataset,
    'OpenPCDetFrameDataset': OpenPCDetFrameDataset,
}


def _seed_worker(worker_id):
    # torch draws a fresh base seed per epoch, so augmentations differ between epochs
    info = torch.utils.data.get_worker_info()
    info.dataset.set_seed(info.seed % 2 ** 32)


def build_dataloader(dataset_cfg, batch_size, dist, workers=0, training=True, split=None, root_path=None,
                     logger=None, seed=None):
    """``(sot_dataset, dataloader, sampler)``.

    The frame dataset class is ``dataset_cfg.DATASET`` (DATASET registry). ``split`` defaults
    to ``DATA_SPLIT.train`` / ``DATA_SPLIT.test`` of the config (``train`` / ``test`` when
    absent). Test mode yields lists of whole :class:`Tracklet` records. ``sampler``: None
    (shuffled), DistributedSampler with ``dist``, or a weighted one with ``HARD_CASE_WEIGHTS``
    (:func:`~pcdet_sot.datasets.pair_sampling.build_sampler`).
    """
    if 'DATASET' not in dataset_cfg:
        raise KeyError("dataset config has no DATASET name (e.g. DATASET: KittiTrackingDataset)")
    mode = 'train' if training else 'test'
    if split is None:
        split = dataset_cfg.get('DATA_SPLIT', {}).get(mode, mode)
    frame_cls = get_module('DATASET', dataset_cfg.DATASET)
    frame_dataset = frame_cls(dataset_cfg, split=split, root_path=root_path, logger=logger)
    dataset = SOTDatasetTemplate(dataset_cfg, frame_dataset, training=training, logger=logger, seed=seed)
    generator = None
    if seed is not None:
        generator = torch.Generator()
        generator.manual_seed(seed)
    sampler = build_sampler(dataset, dist, training, generator)   # weighted with HARD_CASE_WEIGHTS
    dataloader = DataLoader(dataset, batch_size=batch_size, shuffle=training and sampler is None,
                            sampler=sampler, num_workers=workers, collate_fn=SOTDatasetTemplate.collate_batch,
                            pin_memory=False, drop_last=False, worker_init_fn=_seed_worker,
                            generator=generator)
    return dataset, dataloader, sampler
