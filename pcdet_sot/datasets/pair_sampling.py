"""How the training pairs are drawn, from the labels only (no scan read), once when the dataset is
built: the search centre's offset from the ground truth and the weights of hard cases.

``SEARCH_OFFSET_DRAW`` (a section of DATA_CONFIG)::

    MODE         'uniform' (the default): U(+-SEARCH_OFFSET) per axis (x, y, z), the draw of
                 before this key, with the same RNG draws;
                 'displacement': the offset the tracker meets at test time (the paper's protocol
                 centres the search on the previous box, in the current scan's LiDAR frame, with no
                 ego-motion compensation): the box centre k labelled frames earlier in the same
                 tracklet less the search frame's box centre (x, y, z), plus U(+-JITTER), each axis
                 clipped to MAX_OFFSET_FRACTION of the search range on that side (the ground truth
                 stays inside the search area). A search frame i with fewer than k frames before it
                 takes box i less box i + k (the same pair seen from the later frame); where the
                 tracklet has no frame i + k either, one of every tracklet's displacements over k
                 frames, at random.
    GAP_WEIGHTS  [w1, w2, ...]: the probabilities of k = 1, 2, ... (normalised; default
                 [0.9, 0.1]: mostly the previous frame; k = 2 stands in for a frame where the tracker
                 kept the previous box, so the next search is two frames of motion off)
    JITTER       [jx, jy] or [jx, jy, jz] half-widths in metres (default [0.1, 0.1]: the previous
                 prediction's error); jz needs SEARCH_FRAME_Z previous_box, as SEARCH_OFFSET's z

``HARD_CASE_WEIGHTS`` (a section): the weight of a training sample (a search frame) in the pair
sampler is the largest weight of the hard conditions its box meets, 1 when it meets none::

    FAR          box centre farther than FAR_RANGE (x-y distance to the sensor, default 40 m)
    OCCLUDED     KITTI ``occluded`` >= 1
    TRUNCATED    KITTI ``truncated`` >= 1

Every weight defaults to 1 (off: the dataloader keeps its plain sampler). Few points in the box
have no cheap count before a scan is read; range stands in for them (a LiDAR's points on a box
fall as 1 / range^2), occlusion too. OCCLUDED / TRUNCATED other than 1 need labels with those
fields (``get_annotations`` keys ``occluded`` / ``truncated``, as the KITTI reader gives).

Samplers (:func:`build_sampler`): weighted draws with replacement; under DistributedDataParallel
every rank draws the same sequence (seed + epoch) and keeps every ``num_replicas``-th index, as
:class:`~torch.utils.data.DistributedSampler` splits one permutation.
"""
import math

import numpy as np
import torch
from torch.utils.data import DistributedSampler, Sampler, WeightedRandomSampler

from pcdet_sot.config_schema import OneOf

OFFSET_MODES = ('uniform', 'displacement')
OFFSET_DRAW_DEFAULTS = {'MODE': 'uniform', 'GAP_WEIGHTS': [0.9, 0.1], 'JITTER': [0.1, 0.1]}
HARD_CASE_DEFAULTS = {'FAR': 1.0, 'OCCLUDED': 1.0, 'TRUNCATED': 1.0, 'FAR_RANGE': 40.0}
MAX_OFFSET_FRACTION = 0.9
PAIR_SAMPLING_KEYS = {'SEARCH_OFFSET_DRAW': {'MODE': OneOf(*OFFSET_MODES), 'GAP_WEIGHTS': [float], 'JITTER': [float]},
                      'HARD_CASE_WEIGHTS': {'FAR': float, 'OCCLUDED': float, 'TRUNCATED': float,
                                            'FAR_RANGE': float}}


def _section(dataset_cfg, key, defaults):
    given = dataset_cfg.get(key) or {}
    if not isinstance(given, dict):
        raise ValueError(f'DATA_CONFIG.{key}: {given!r} is not a section; keys: {", ".join(defaults)}')
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise ValueError(f'DATA_CONFIG.{key}: unknown key {unknown[0]!r}; keys: {", ".join(defaults)}')
    return {**defaults, **given}


def _vector(key, value, sizes, sizes_text):
    """``value`` as a float64 vector of one of ``sizes`` (``sizes_text`` in words), finite and >= 0, or
    a ValueError naming ``key``."""
    try:
        vec = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f'DATA_CONFIG.{key}: {value!r} is not a list of numbers') from None
    if vec.size not in sizes or not np.all(np.isfinite(vec)) or np.any(vec < 0):
        raise ValueError(f'DATA_CONFIG.{key}: {vec.tolist()} must be {sizes_text} finite numbers >= 0')
    return vec


def offset_draw_options(dataset_cfg, reference_z):
    """``SEARCH_OFFSET_DRAW`` checked: dict ``mode`` (str), ``gap_probs`` (K,) float64 summing to 1
    (k = 1..K), ``jitter`` (3,) float64 half-widths (z 0 unless given)."""
    opts = _section(dataset_cfg, 'SEARCH_OFFSET_DRAW', OFFSET_DRAW_DEFAULTS)
    if opts['MODE'] not in OFFSET_MODES:
        raise ValueError(f"DATA_CONFIG.SEARCH_OFFSET_DRAW.MODE: {opts['MODE']!r} is not one of "
                         f"{', '.join(OFFSET_MODES)}")
    gaps = _vector('SEARCH_OFFSET_DRAW.GAP_WEIGHTS', opts['GAP_WEIGHTS'], range(1, 33), '1 to 32')
    if gaps.sum() <= 0:
        raise ValueError(f'DATA_CONFIG.SEARCH_OFFSET_DRAW.GAP_WEIGHTS: {gaps.tolist()} sums to 0')
    jitter = _vector('SEARCH_OFFSET_DRAW.JITTER', opts['JITTER'], (2, 3), '2 or 3')
    if jitter.size == 3 and jitter[2] != 0 and not reference_z:
        raise ValueError(f'DATA_CONFIG.SEARCH_OFFSET_DRAW.JITTER: a z jitter ({jitter[2]}) needs SEARCH_FRAME_Z '
                         f'previous_box (with absolute z the search frame ignores the centre\'s z)')
    return dict(mode=opts['MODE'], gap_probs=gaps / gaps.sum(), jitter=np.r_[jitter, 0.0][:3])


class DisplacementOffsets:
    """The ``displacement`` mode of ``SEARCH_OFFSET_DRAW`` (module docstring) over ``tracklets``
    (:class:`~pcdet_sot.datasets.tracklets.Tracklet`, boxes ``(T, 7)``), with ``gap_probs`` (K,),
    ``jitter`` (3,) and ``point_cloud_range`` (6,) from :func:`offset_draw_options` / the config.

    ``table`` ``(sum T, K, 3)``: each search frame's displacement for k = 1..K (NaN: none, frame
    i has neither i - k nor i + k); ``pools``: K arrays ``(N_k, 3)`` of every displacement over k frames;
    ``bounds`` ``(2, 3)``: the clip of an offset, low and high."""

    def __init__(self, tracklets, gap_probs, jitter, point_cloud_range):
        self.gap_probs, self.jitter = np.asarray(gap_probs, dtype=np.float64), np.asarray(jitter, dtype=np.float64)
        pcr = np.asarray(point_cloud_range, dtype=np.float64)
        self.bounds = np.stack([-pcr[3:6], -pcr[0:3]]) * MAX_OFFSET_FRACTION  # gt = -offset in the search frame
        self.starts = np.r_[0, np.cumsum([len(t) for t in tracklets])].astype(np.int64)
        self.table = np.full((self.starts[-1], self.gap_probs.size, 3), np.nan)
        self.pools = []
        for k in range(1, self.gap_probs.size + 1):
            parts = []
            for t, trk in enumerate(tracklets):
                centres = np.asarray(trk.boxes, dtype=np.float64)[:, :3]
                if len(centres) <= k:
                    continue
                back = centres[:-k] - centres[k:]   # row j: box j less box j + k (earlier less later)
                rows = np.arange(len(centres))
                rows = rows[(rows >= k) | (rows + k < len(centres))]   # the others: a pool row
                self.table[self.starts[t] + rows, k - 1] = back[np.where(rows >= k, rows - k, rows)]
                parts.append(back)
            if not parts and self.gap_probs[k - 1] > 0:
                raise ValueError(f'DATA_CONFIG.SEARCH_OFFSET_DRAW.GAP_WEIGHTS: k = {k} has weight '
                                 f'{self.gap_probs[k - 1]:g} but no tracklet has more than {k} frames')
            self.pools.append(np.concatenate(parts) if parts else np.zeros((0, 3)))

    def reach(self):
        """The largest |x| or |y| of an offset drawn (metres)."""
        return float(np.abs(self.bounds[:, :2]).max())

    def draw(self, rng, tracklet_index, search_pos):
        """One offset ``(3,)`` (x, y, z; world axes) for the search frame ``search_pos`` of the tracklet:
        draws k, then (without a displacement of its own) a pool row, then the jitter."""
        k = int(rng.choice(self.gap_probs.size, p=self.gap_probs))
        offset = self.table[self.starts[tracklet_index] + search_pos, k]
        if np.isnan(offset[0]):
            offset = self.pools[k][int(rng.integers(len(self.pools[k])))]
        offset = offset + rng.uniform(-self.jitter, self.jitter)
        return np.clip(offset, self.bounds[0], self.bounds[1])


def hard_case_options(dataset_cfg):
    """``HARD_CASE_WEIGHTS`` checked: dict of its keys (module docstring) as floats; None when off
    (every weight 1)."""
    opts = _section(dataset_cfg, 'HARD_CASE_WEIGHTS', HARD_CASE_DEFAULTS)
    for key, value in opts.items():
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
        if not ok:
            raise ValueError(f'DATA_CONFIG.HARD_CASE_WEIGHTS.{key}: {value!r} is not a finite number > 0')
    opts = {k: float(v) for k, v in opts.items()}
    return None if all(opts[k] == 1.0 for k in ('FAR', 'OCCLUDED', 'TRUNCATED')) else opts


def hard_case_weights(opts, tracklets, describe='the dataset'):
    """Per-sample weights ``(sum T,)`` float64 (one per frame of every tracklet, in order) of
    :func:`hard_case_options` ``opts``: the largest weight of the conditions a box meets, else 1."""
    weights = []
    for trk in tracklets:
        boxes = np.asarray(trk.boxes, dtype=np.float64)
        w = np.full(len(boxes), np.nan)
        for key, field in (('FAR', None), ('OCCLUDED', 'occluded'), ('TRUNCATED', 'truncated')):
            if opts[key] == 1.0:
                continue
            if field is None:
                hit = np.hypot(boxes[:, 0], boxes[:, 1]) > opts['FAR_RANGE']
            else:
                values = getattr(trk, field, None)
                if values is None:
                    raise ValueError(f'DATA_CONFIG.HARD_CASE_WEIGHTS.{key}: {opts[key]:g} needs {field} labels, '
                                     f'which {describe} does not give (sequence {trk.seq}, object {trk.obj_id})')
                hit = np.asarray(values) >= 1
            w[hit] = np.fmax(w[hit], opts[key])
        weights.append(np.where(np.isnan(w), 1.0, w))
    return np.concatenate(weights) if weights else np.zeros(0)


class WeightedDistributedSampler(Sampler):
    """Weighted draws with replacement split across ranks: each epoch, ``ceil(n / num_replicas) *
    num_replicas`` indices drawn by ``weights`` (n,) from a generator seeded with ``seed + epoch``
    (the same on every rank, whatever the rank's own seed), of which rank ``r`` takes indices
    r, r + num_replicas, ... (``set_epoch`` as DistributedSampler; no other state)."""

    def __init__(self, weights, num_replicas=None, rank=None, seed=0):
        if num_replicas is None or rank is None:
            import torch.distributed as dist
            num_replicas = dist.get_world_size() if num_replicas is None else num_replicas
            rank = dist.get_rank() if rank is None else rank
        self.weights = torch.as_tensor(np.asarray(weights), dtype=torch.float64)
        self.num_replicas, self.rank, self.seed, self.epoch = num_replicas, rank, seed, 0
        self.num_samples = math.ceil(len(self.weights) / num_replicas)

    def set_epoch(self, epoch):
        self.epoch = epoch

    def __len__(self):
        return self.num_samples

    def __iter__(self):
        generator = torch.Generator()
        generator.manual_seed(self.seed + self.epoch)
        draws = torch.multinomial(self.weights, self.num_samples * self.num_replicas, replacement=True,
                                  generator=generator)
        return iter(draws[self.rank::self.num_replicas].tolist())


def build_sampler(dataset, dist, training, generator=None):
    """The dataloader's sampler: None (the DataLoader shuffles) or DistributedSampler, as before,
    unless ``dataset.sample_weights`` is set (training with HARD_CASE_WEIGHTS): then
    WeightedRandomSampler (``generator``: the DataLoader's) or, with ``dist``,
    :class:`WeightedDistributedSampler`; one epoch draws ``len(dataset)`` samples in all."""
    weights = getattr(dataset, 'sample_weights', None) if training else None
    if weights is None:
        return DistributedSampler(dataset, shuffle=training) if dist else None
    if dist:
        return WeightedDistributedSampler(weights)
    return WeightedRandomSampler(torch.as_tensor(weights, dtype=torch.float64), len(weights), replacement=True,
                                 generator=generator)
