"""Frames -> Siamese samples: training pairs (template, search, ground truth) or, for
evaluation, whole tracklets.

The pair itself (crops, pillarization, collate; the sample keys) is
:class:`~pcdet_sot.datasets.processor.pair.PairProcessor`, which the online tracker uses too;
this dataset picks the frames, jitters the search centre and augments the search.
"""
import logging

import numpy as np
from torch.utils.data import Dataset

from pcdet_sot.datasets.processor import (AUGMENTOR_KEYS, PILLARIZE_KEYS, CropCache, SearchAugmentor,
                                          boxes_to_search_frame, crop_axis_aligned, enlarge_box)
from pcdet_sot.datasets.pair_sampling import (PAIR_SAMPLING_KEYS, DisplacementOffsets, hard_case_options,
                                              hard_case_weights, offset_draw_options)
from pcdet_sot.datasets.processor.pair import BRANCHES, PairProcessor, load_data_to_device  # noqa: F401
from pcdet_sot.datasets.tracklets import Tracklet, build_tracklets


def search_offset(dataset_cfg, pcr, reference_z):
    """``SEARCH_OFFSET`` as ``(3,)`` half-widths of the search centre's jitter (x, y, z)."""
    offset = np.asarray(dataset_cfg.get('SEARCH_OFFSET', (pcr[3:5] - pcr[0:2]) / 4), dtype=np.float64).reshape(-1)
    if offset.size not in (2, 3):
        raise ValueError(f'DATA_CONFIG.SEARCH_OFFSET: {offset.tolist()} has {offset.size} values, not 2 (x, y) '
                         f'or 3 (x, y, z)')
    if offset.size == 3 and offset[2] != 0 and not reference_z:
        raise ValueError(f'DATA_CONFIG.SEARCH_OFFSET: a z jitter ({offset[2]}) needs SEARCH_FRAME_Z previous_box '
                         f'(with absolute z the search frame ignores the centre\'s z)')
    return np.r_[offset, 0.0][:3]


class SOTDatasetTemplate(Dataset):
    """Siamese adapter over a :class:`FrameDataset`.

    Config keys (beyond those of :class:`PairProcessor`, its ``processor``): ``CATEGORY``;
    training only: ``SEARCH_OFFSET`` [ox, oy] or [ox, oy, oz] (uniform +-jitter of the search centre,
    default a quarter of the range's x, y extent and no z jitter; oz needs ``SEARCH_FRAME_Z``
    ``previous_box``, where the search frame's z follows the centre), ``TEMPLATE_FRAME_RANGE``
    (template frame within +-this many frames, 5), ``RESAMPLE_POINTS_THRESHOLD`` (pairs whose template or
    search has <= this many points or pillars are redrawn, 20), ``DATA_AUGMENTOR``
    (search only, see ``processor/augment.py``); ``SEARCH_OFFSET_DRAW`` (the search centre's offset
    drawn uniformly, the default, or from the labels' box displacements) and ``HARD_CASE_WEIGHTS``
    (far / occluded / truncated boxes drawn more often): ``pair_sampling.py``.

    Training: one item per annotated frame of every tracklet (the search frame), returned as a
    pair. Test: one item per tracklet (the :class:`Tracklet`; ``iter_frames`` loads its scans).
    """
    MAX_DRAWS = 100
    CONFIG_KEYS = {**PILLARIZE_KEYS, 'DATA_SPLIT': {'train': str, 'test': str}, 'CATEGORY': str,
                   'SEARCH_OFFSET': [float], 'TEMPLATE_FRAME_RANGE': int, 'TEMPLATE_SCALE': float,
                   'TEMPLATE_OFFSET': float, 'SEARCH_FRAME_Z': str, 'RESAMPLE_POINTS_THRESHOLD': int,
                   'CROP_CACHE': {'ENABLED': bool, 'PATH': str}, 'DATA_AUGMENTOR': AUGMENTOR_KEYS,
                   **PAIR_SAMPLING_KEYS}

    def __init__(self, dataset_cfg, frame_dataset, training, logger=None, seed=None):
        self.dataset_cfg = dataset_cfg
        self.frame_dataset = frame_dataset
        self.training = training
        self.logger = logger or logging.getLogger(__name__)
        if 'CATEGORY' not in dataset_cfg:
            raise KeyError(f"dataset config has no CATEGORY; valid categories: "
                           f"{', '.join(frame_dataset.CATEGORIES)}")
        self.category = dataset_cfg.CATEGORY
        self.processor = PairProcessor(dataset_cfg, training)

        pcr = self.processor.point_cloud_range.astype(np.float64)
        self.search_offset = search_offset(dataset_cfg, pcr, self.processor.reference_z)
        self.offset_draw = offset_draw_options(dataset_cfg, self.processor.reference_z)
        self.hard_cases = hard_case_options(dataset_cfg)
        self.template_frame_range = int(dataset_cfg.get('TEMPLATE_FRAME_RANGE', 5))
        self.resample_threshold = int(dataset_cfg.get('RESAMPLE_POINTS_THRESHOLD', 20))
        self.augmentor = SearchAugmentor(dataset_cfg.get('DATA_AUGMENTOR')) if training else None

        self.crop_cache = None
        cache_cfg = dataset_cfg.get('CROP_CACHE', {})
        self.tracklets = frame_dataset.filter_tracklets(build_tracklets(frame_dataset, self.category), training)
        self.samples = [(t, i) for t, trk in enumerate(self.tracklets) for i in range(len(trk))]
        if training and not self.samples:
            raise ValueError(f"empty training set: no {self.category} frames in {frame_dataset.describe()}; "
                             f"check DATA_PATH, SPLITS / DATA_SPLIT and CATEGORY")
        self.displacements = None   # SEARCH_OFFSET_DRAW displacement: the labels' offsets (pair_sampling.py)
        if training and self.offset_draw['mode'] == 'displacement':
            self.displacements = DisplacementOffsets(self.tracklets, self.offset_draw['gap_probs'],
                                                     self.offset_draw['jitter'], pcr)
        self.sample_weights = self.sample_probs = None   # (len(samples),) with HARD_CASE_WEIGHTS, training
        if training and self.hard_cases is not None:
            self.sample_weights = hard_case_weights(self.hard_cases, self.tracklets, frame_dataset.describe())
            self.sample_probs = self.sample_weights / self.sample_weights.sum()
        if training and cache_cfg.get('ENABLED', False):   # after the offsets: their reach sizes the regions
            self.crop_cache = CropCache(cache_cfg['PATH'], self._region_half_extent(), frame_dataset)
        self.rng = np.random.default_rng(seed)
        self.logger.info(f"{type(frame_dataset).__name__} {self.category}: {len(self.tracklets)} tracklets, "
                         f"{len(self.samples)} frames ({'train' if training else 'test'} mode)")
        if self.displacements is not None or self.sample_weights is not None:
            hard = 0.0 if self.sample_weights is None else float(self.sample_probs[self.sample_weights != 1].sum())
            self.logger.info(f"pair sampling: search offsets {self.offset_draw['mode']}, hard cases "
                             f"{self.hard_cases} ({100 * hard:.1f} % of the draws weighted other than 1)")

    def set_seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def __len__(self):
        return len(self.samples) if self.training else len(self.tracklets)

    # ---------------------------------------------------------------- training pairs
    def _search_precrop_half(self):
        """Half-size of the square cut around the search centre before augmentation."""
        pcr = self.processor.point_cloud_range.astype(np.float64)
        margin = self.augmentor.crop_margin() if self.augmentor is not None and self.augmentor.ops else 1.0
        return np.abs(pcr[[0, 1, 3, 4]]).max() * margin

    def _region_half_extent(self):
        """Half-size of the region around an object centre that holds every search pre-crop
        (any jitter) of a pair; templates wider than that use their own extent (see ``_scan_near``)."""
        reach = np.abs(self.search_offset).max() if self.displacements is None else self.displacements.reach()
        return self._search_precrop_half() + reach + 1e-3

    def _scan_near(self, tracklet, pos):
        """The scan of frame ``pos`` of ``tracklet``, or (crop cache on) its region around the object."""
        frame = tracklet.frames[pos]
        if self.crop_cache is None:
            return self.frame_dataset.get_points(tracklet.seq, frame)
        box = enlarge_box(tracklet.boxes[pos], self.processor.template_scale, self.processor.template_offset)
        if 0.5 * np.hypot(box[3], box[4]) >= self.crop_cache.half_extent:
            return self.frame_dataset.get_points(tracklet.seq, frame)
        return self.crop_cache.region(tracklet.seq, tracklet.obj_id, frame, tracklet.boxes[pos, :2])

    def _augmented_search(self, scan, search_center, gt_search):
        pcr = self.processor.point_cloud_range.astype(np.float64)
        half = self._search_precrop_half()
        pre = crop_axis_aligned(scan, (-half, -half, -np.inf), (half, half, np.inf), search_center)
        points, gt_search = self.augmentor(pre, gt_search, self.rng)
        return crop_axis_aligned(points, pcr[:3], pcr[3:]), gt_search

    def make_training_pair(self, tracklet_index, search_pos, template_pos):
        """The pair (search = frame ``search_pos`` of the tracklet, template = frame
        ``template_pos``) with a jittered search centre and search augmentation; ``None`` when
        the template or search has too few points or pillars."""
        trk = self.tracklets[tracklet_index]
        search_frame, template_frame = trk.frames[search_pos], trk.frames[template_pos]
        template_box, gt_box = trk.boxes[template_pos], trk.boxes[search_pos]
        search_scan = self._scan_near(trk, search_pos)
        template_scan = search_scan if template_pos == search_pos else self._scan_near(trk, template_pos)

        template_points = self.processor.crop_template(template_scan, template_box)
        if self.displacements is None:
            jitter = self.rng.uniform(-self.search_offset, self.search_offset)
        else:
            jitter = self.displacements.draw(self.rng, tracklet_index, search_pos)
        search_center = self.processor.search_center(gt_box[:3] + jitter)
        gt_search = boxes_to_search_frame(gt_box, search_center)[0]
        if self.augmentor is not None and self.augmentor.ops:
            search_points, gt_search = self._augmented_search(search_scan, search_center, gt_search)
        else:
            search_points = self.processor.crop_search(search_scan, search_center)

        limit = self.resample_threshold
        if template_points.shape[0] <= limit or search_points.shape[0] <= limit:
            return None
        sample = self.processor.prepare_sample(template_points, search_points, template_box[3:6], search_center,
                                               gt_box=gt_search, search_heading=gt_search[6], rng=self.rng)
        if min(sample[b]['voxel_num_points'].shape[0] for b in BRANCHES) <= limit:
            return None
        sample['sample_info'] = dict(seq=trk.seq, obj_id=trk.obj_id, search_frame=search_frame,
                                     template_frame=template_frame)
        return sample

    def _draw_template_pos(self, tracklet_index, search_pos):
        frames = np.asarray(self.tracklets[tracklet_index].frames)
        near = np.flatnonzero(np.abs(frames - frames[search_pos]) <= self.template_frame_range)
        near = near[near != search_pos]
        return int(self.rng.choice(near)) if near.size else search_pos

    def __getitem__(self, index):
        if not self.training:
            return self.tracklets[index]
        for _ in range(self.MAX_DRAWS):
            tracklet_index, search_pos = self.samples[index]
            sample = self.make_training_pair(tracklet_index, search_pos,
                                             self._draw_template_pos(tracklet_index, search_pos))
            if sample is not None:
                return sample
            index = int(self.rng.integers(len(self.samples))) if self.sample_probs is None else \
                int(self.rng.choice(len(self.samples), p=self.sample_probs))
        raise RuntimeError(f"{type(self.frame_dataset).__name__} {self.category}: no training pair with more "
                           f"than {self.resample_threshold} points and pillars in template and search after "
                           f"{self.MAX_DRAWS} draws; are the scans present under the data path?")

    # ---------------------------------------------------------------- evaluation
    def iter_frames(self, tracklet):
        """Yield ``dict(frame, points (N, C), gt_box (7,))`` along a tracklet, scans read lazily."""
        for frame, box in zip(tracklet.frames, tracklet.boxes):
            yield dict(frame=frame, points=self.frame_dataset.get_points(tracklet.seq, frame), gt_box=box)

    # ---------------------------------------------------------------- batching
    @staticmethod
    def collate_batch(samples):
        """Training pairs -> batch_dict (:meth:`PairProcessor.collate_batch`); test-mode tracklets -> a list."""
        if samples and isinstance(samples[0], Tracklet):
            return list(samples)
        return PairProcessor.collate_batch(samples)
