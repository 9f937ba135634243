"""Search samples for the analysis tools (``tools/analysis/vfe_histograms.py``, ``tools/analysis/tsne_features.py``):
object frames drawn from test tracklets, search areas around a centre, their pillars as a
batch branch dict, and the branch modules (VFE, scatter, backbone) run on it.

A *search sample* here is what the network sees in one tracking step: the points of the
axis-aligned ``POINT_CLOUD_RANGE`` around a centre (in the search frame of ``processor.search_center``), the
centre being the object's ground-truth centre (foreground) or a place away from every
labelled object (background).
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..config import cfg_from_list, cfg_from_yaml_file
from ..datasets.processor import crop_axis_aligned
from ..datasets.processor.pair import PairProcessor, load_data_to_device
from ..utils.box_utils import points_in_box


@dataclass
class SearchSample:
    """One search area: ``points`` (N, C) in the search frame, ``gt_box`` (7,) of the object
    in that frame (None for background), ``label`` (class name or ``'background'``)."""
    seq: str
    frame: int
    center: np.ndarray
    points: np.ndarray
    gt_box: np.ndarray
    label: str


def _range_half(processor):
    pcr = np.asarray(processor.point_cloud_range, dtype=np.float64)
    return np.abs(pcr[[0, 1, 3, 4]]).max()


def search_area(processor, scan, center, margin=1.0):
    """Points of ``scan`` within ``margin`` x the range's x/y half extent around ``center``
    (all heights), in the search frame of ``center``; ``margin`` 1 keeps the range's z limits."""
    pcr = np.asarray(processor.point_cloud_range, dtype=np.float64)
    shift = processor.search_center(center)
    if margin == 1.0:
        return crop_axis_aligned(scan, pcr[:3], pcr[3:], shift)
    half = _range_half(processor) * margin
    return crop_axis_aligned(scan, (-half, -half, -np.inf), (half, half, np.inf), shift)


def object_samples(dataset, tracklets, num, rng, min_points=10, margin=1.0):
    """Up to ``num`` foreground :class:`SearchSample` of distinct random (tracklet, frame)
    pairs whose ground-truth box holds at least ``min_points`` points (``dataset``: a
    ``SOTDatasetTemplate``, for its frames and its pair processor)."""
    frame_dataset, processor = dataset.frame_dataset, dataset.processor
    pairs = [(t, k) for t, trk in enumerate(tracklets) for k in range(len(trk))]
    out = []
    for i in rng.permutation(len(pairs)):
        if len(out) >= num:
            break
        trk = tracklets[pairs[i][0]]
        k = pairs[i][1]
        box = np.asarray(trk.boxes[k], dtype=np.float64)
        scan = frame_dataset.get_points(trk.seq, trk.frames[k])
        if points_in_box(scan, box).sum() < min_points:
            continue
        gt = box.copy()
        gt[:2] = 0.0
        out.append(SearchSample(trk.seq, trk.frames[k], box[:3].copy(), search_area(processor, scan, box[:3], margin),
                                gt, str(trk.category)))
    return out


def background_samples(dataset, foreground, rng, min_points=10, tries=20):
    """One background :class:`SearchSample` per foreground sample where one is found: the
    same scan, centred 1-2 range half extents away in a random direction, with no labelled
    object (any class) whose footprint reaches into the area, and at least ``min_points`` points."""
    frame_dataset, processor = dataset.frame_dataset, dataset.processor
    half = _range_half(processor)
    out = []
    for fg in foreground:
        ann = frame_dataset.get_annotations(fg.seq)
        boxes = np.asarray(ann['boxes'])[ann['frames'] == fg.frame].reshape(-1, 7)
        reach = half + 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])
        scan = frame_dataset.get_points(fg.seq, fg.frame)
        for _ in range(tries):
            angle, dist = rng.uniform(-np.pi, np.pi), rng.uniform(1.0, 2.0) * 2 * half
            center = fg.center + np.array([dist * np.cos(angle), dist * np.sin(angle), 0.0])
            if np.any(np.abs(boxes[:, :2] - center[:2]).max(axis=1) < reach):
                continue
            points = search_area(processor, scan, center)
            if len(points) >= min_points:
                out.append(SearchSample(fg.seq, fg.frame, center, points, None, 'background'))
                break
    return out


def pillar_branch(processor, points_list, device='cpu'):
    """Pillars of several search-frame point sets as one branch dict of torch tensors
    (``voxels``, ``voxel_num_points``, ``voxel_coords`` with the sample index, ``batch_size``),
    collated exactly as the network's batches are."""
    pillars = [processor.pillarizer(p) for p in points_list]
    batch = PairProcessor.collate_batch([dict(template=p, search=p) for p in pillars])
    return load_data_to_device(batch, device)['search']


@torch.no_grad()
def run_branch(model, branch, upto='backbone_2d'):
    """The model's branch modules (``vfe``, ``map_to_bev``, ``backbone_2d``) on one branch dict in
    the order of its walk (``Tracker3DTemplate.steps``), stopping after ``upto``; returns the branch dict."""
    if upto not in model.branch_modules:
        raise ValueError(f"upto must be one of the branch modules {model.branch_modules}, got {upto!r}")
    for name, module, on_branch in model.steps():
        if on_branch:
            branch = module(branch)
            if name == upto:
                break
    return branch


def checkpoint_labels(ckpts):
    """Short distinct labels for checkpoint paths: the file names, or ``<run>/<file>`` (the run
    folder above ``ckpt/``) when file names repeat, or the full paths when those repeat too."""
    paths = [Path(c) for c in ckpts]
    for labels in ([p.name for p in paths], [f'{p.parent.parent.name}/{p.name}' for p in paths]):
        if len(set(labels)) == len(labels):
            return labels
    return [str(p) for p in paths]


def load_cfg(cfg_file, set_cfgs=None):
    """A config file with ``--set KEY VALUE ...`` overrides applied."""
    cfg = cfg_from_yaml_file(cfg_file)
    if set_cfgs:
        cfg_from_list(list(set_cfgs), cfg)
    return cfg


def check_checkpoint_args(parser, args):
    """Shared ``--cfg_file`` / ``--ckpt`` / ``--names`` checks of the multi-checkpoint tools."""
    if len(args.cfg_file) not in (1, len(args.ckpt)):
        parser.error(f'give one --cfg_file for all checkpoints or one per checkpoint '
                     f'({len(args.cfg_file)} configs, {len(args.ckpt)} checkpoints)')
    if args.names is not None and len(args.names) != len(args.ckpt):
        parser.error(f'--names needs one name per checkpoint ({len(args.names)} names, {len(args.ckpt)} checkpoints)')
    if args.names is not None and len(set(args.names)) != len(args.names):
        parser.error(f'--names must be distinct, got {args.names}')
