"""Where a tracker loses the object (``tools/diagnose_tracking.py``): two result sets of one split
(``results.json`` records, :mod:`pcdet_sot.tracking.evaluator`) compared frame by frame, their IoU
binned by what makes a frame hard, and the cause of each tracklet's loss.

Plain records and arrays in, plain dicts out; reading labels and scans is the tool's part
(:func:`frame_attributes` takes a KITTI frame dataset).

Frames: every frame after a tracklet's first (the first one is the given box, IoU 1 for any
tracker, and is left out of the bins). A frame is identified by ``(seq, obj_id, frame)``; both
result sets must hold the same frames with the same ground truth.

Bins (:data:`BINNINGS`): the horizontal range of the ground-truth centre from the sensor, the
LiDAR points in the ground-truth box, KITTI's ``occluded`` (0-3) and ``truncated`` (0-2) label
fields, and the frames since init (the record's ``frame_index``). Per bin: frames, mean IoU
and Success (:func:`~pcdet_sot.tracking.metrics.success_auc` of the bin's frames) of each.

Lost: a tracklet is lost at its first frame with IoU < :data:`LOST_IOU`. The cause at that
frame (:func:`lost_cause`, the first that applies, in :data:`CAUSES` order): the tracker's
fallback status (``empty_search``, ``empty_template``, ``no_foreground``); the heading off by
more than :data:`HEADING_OFF_DEG` (``heading_flip`` beyond :data:`FLIP_DEG`, else ``heading``);
with the heading right, the predicted centre outside the ground-truth box's footprint
(``centre_xy``) or more than half its height away (``centre_z``); a side more than
:data:`SIZE_RATIO` times too large or too small (``size``); else ``other``.
"""
from dataclasses import dataclass

import numpy as np

from ..utils.box_utils import limit_period, points_in_box, world_to_box_points
from .metrics import success_auc

LOST_IOU = 0.1
HEADING_OFF_DEG = 30.0
FLIP_DEG = 150.0
SIZE_RATIO = 1.5
STATUS_CAUSES = ('empty_search', 'empty_template', 'no_foreground')
CAUSES = STATUS_CAUSES + ('heading_flip', 'heading', 'centre_xy', 'centre_z', 'size', 'other')
ATTRIBUTES = ('points_in_box', 'occluded', 'truncated')   # what frame_attributes reads per frame


@dataclass(frozen=True)
class Binning:
    """How one frame value is binned: ``edges`` are the bins' lower edges (ascending; the last
    bin is open-ended); ``integer`` values name a bin ``[a, b)`` ``a-(b-1)``; ``names`` makes it
    categorical: bin i holds exactly the value ``edges[i]`` and is called ``names[i]``."""
    key: str
    title: str
    edges: tuple
    integer: bool = False
    names: tuple = ()

    def labels(self):
        if self.names:
            return list(self.names)
        last = [f'{self.edges[-1]:g}+']
        if self.integer:
            return [str(a) if b - a == 1 else f'{a}-{b - 1}' for a, b in zip(self.edges, self.edges[1:])] + last
        return [f'{a:g}-{b:g}' for a, b in zip(self.edges, self.edges[1:])] + last

    def assign(self, values):
        """The bin index of each value; a value below the first edge, or (categorical) not one
        of the edges, is an error naming it."""
        values = np.asarray(values, dtype=np.float64)
        edges = np.asarray(self.edges, dtype=np.float64)
        if self.names:
            index = np.searchsorted(edges, values)
            bad = (index >= len(edges)) | (edges[np.minimum(index, len(edges) - 1)] != values)
        else:
            index = np.searchsorted(edges, values, side='right') - 1
            bad = (index < 0) | ~np.isfinite(values)
        if bad.any():
            valid = ', '.join(f'{e:g}' for e in self.edges) if self.names else f'>= {self.edges[0]:g}'
            raise ValueError(f"{self.key} = {values[bad][0]:g} cannot be binned (valid: {valid})")
        return index


BINNINGS = (
    Binning('distance', 'distance to the sensor (m, ground-truth centre, x-y)', (0, 20, 40, 80)),
    Binning('points_in_box', 'LiDAR points in the ground-truth box', (0, 1, 10, 50), integer=True),
    Binning('occluded', 'KITTI occlusion (label field)', (0, 1, 2, 3),
            names=('0 fully visible', '1 partly occluded', '2 largely occluded', '3 unknown')),
    Binning('truncated', 'KITTI truncation (label field)', (0, 1, 2),
            names=('0 not truncated', '1 partly truncated', '2 largely truncated')),
    Binning('frames_since_init', 'frames since init', (1, 11, 51), integer=True),
)


def frame_key(record):
    """``(seq, obj_id, frame)`` of a record: what identifies a frame across result sets."""
    return str(record['seq']), int(record['obj_id']), int(record['frame'])


def pair_records(records_a, records_b):
    """``[(record_a, record_b)]`` by frame, in frame order; the two sets must hold the same
    frames (same split, same tracklets) with the same ground-truth boxes."""
    sets = []
    for name, records in (('A', records_a), ('B', records_b)):
        by_key = {}
        for rec in records:
            key = frame_key(rec)
            if key in by_key:
                raise ValueError(f'results {name} hold frame {key} (seq, object, frame) twice')
            by_key[key] = rec
        sets.append(by_key)
    a, b = sets
    only_a, only_b = sorted(a.keys() - b.keys()), sorted(b.keys() - a.keys())
    if only_a or only_b:
        raise ValueError(f'the results hold other frames: {len(only_a)} only in A (first {only_a[:1]}), '
                         f'{len(only_b)} only in B (first {only_b[:1]}); compare runs of the same split and tracklets '
                         f'(seq, object, frame)')
    pairs = []
    for key in sorted(a):
        if not np.allclose(a[key]['gt_box'], b[key]['gt_box'], atol=1e-5):
            raise ValueError(f"frame {key} (seq, object, frame): ground truth {a[key]['gt_box']} in A but "
                             f"{b[key]['gt_box']} in B: the results come from different data")
        pairs.append((a[key], b[key]))
    return pairs


def frame_values(pairs, attributes):
    """The tracked frames (frame_index >= 1) of ``pairs`` as arrays: ``iou_a``, ``iou_b``,
    ``distance``, ``frames_since_init`` and each of :data:`ATTRIBUTES` from ``attributes``
    (``{frame_key: {name: value}}``)."""
    tracked = [(ra, rb) for ra, rb in pairs if ra['frame_index'] >= 1]
    missing = [frame_key(ra) for ra, _ in tracked if frame_key(ra) not in attributes]
    if missing:
        raise KeyError(f'no label / scan attributes for {len(missing)} frames, first {missing[0]} (seq, object, frame)')
    gt = np.array([ra['gt_box'] for ra, _ in tracked], dtype=np.float64).reshape(-1, 7)
    values = dict(iou_a=np.array([ra['iou'] for ra, _ in tracked], dtype=np.float64),
                  iou_b=np.array([rb['iou'] for _, rb in tracked], dtype=np.float64),
                  distance=np.hypot(gt[:, 0], gt[:, 1]),
                  frames_since_init=np.array([ra['frame_index'] for ra, _ in tracked], dtype=np.float64))
    for name in ATTRIBUTES:
        values[name] = np.array([attributes[frame_key(ra)][name] for ra, _ in tracked], dtype=np.float64)
    return values


def _bin_row(label, iou_a, iou_b):
    n = len(iou_a)
    return dict(bin=label, frames=n,
                mean_iou_a=float(iou_a.mean()) if n else None, mean_iou_b=float(iou_b.mean()) if n else None,
                success_a=success_auc(iou_a) if n else None, success_b=success_auc(iou_b) if n else None)


def bin_rows(values, binning):
    """One row per bin of ``binning`` (empty bins too): frames, mean IoU and Success of A and B."""
    index = binning.assign(values[binning.key])
    return [_bin_row(label, values['iou_a'][index == i], values['iou_b'][index == i])
            for i, label in enumerate(binning.labels())]


def lost_cause(record):
    """``(cause, details)`` of a frame (see the module docstring): ``details`` holds the heading
    error (degrees), the predicted centre in the ground-truth box frame and the size ratio."""
    pred = np.asarray(record['pred_box'], dtype=np.float64)
    gt = np.asarray(record['gt_box'], dtype=np.float64)
    heading = abs(float(np.degrees(limit_period(pred[6] - gt[6]))))
    local = world_to_box_points(pred[None, :3], gt)[0]
    ratio = pred[3:6] / gt[3:6]
    details = dict(heading_error_deg=heading, centre_in_box=[float(v) for v in local],
                   size_ratio=[float(v) for v in ratio])
    if record['status'] in STATUS_CAUSES:
        cause = record['status']
    elif heading > HEADING_OFF_DEG:
        cause = 'heading_flip' if heading > FLIP_DEG else 'heading'
    elif abs(local[0]) > gt[3] / 2 or abs(local[1]) > gt[4] / 2:
        cause = 'centre_xy'
    elif abs(local[2]) > gt[5] / 2:
        cause = 'centre_z'
    elif np.any(ratio > SIZE_RATIO) or np.any(ratio < 1 / SIZE_RATIO):
        cause = 'size'
    else:
        cause = 'other'
    return cause, details


def tracklets_of(records):
    """``{(seq, obj_id): records in frame_index order}``."""
    out = {}
    for rec in records:
        out.setdefault((str(rec['seq']), int(rec['obj_id'])), []).append(rec)
    return {key: sorted(recs, key=lambda r: r['frame_index']) for key, recs in sorted(out.items())}


def lost_tracklets(records):
    """One dict per lost tracklet: where (seq, object, frame, frame_index, its length), the IoU,
    status and :func:`lost_cause` at the first frame with IoU < :data:`LOST_IOU`, and the mean IoU
    of the frames after it (``iou_after``, None at the last frame: whether the tracker came back)."""
    lost = []
    for (seq, obj_id), recs in tracklets_of(records).items():
        first = next((r for r in recs if r['frame_index'] >= 1 and r['iou'] < LOST_IOU), None)
        if first is None:
            continue
        cause, details = lost_cause(first)
        after = [r['iou'] for r in recs if r['frame_index'] > first['frame_index']]
        lost.append(dict(seq=seq, obj_id=obj_id, frame=int(first['frame']), frame_index=int(first['frame_index']),
                         length=len(recs), iou=float(first['iou']), status=first['status'], cause=cause,
                         iou_after=float(np.mean(after)) if after else None, **details))
    return lost


def cause_counts(lost):
    """``{cause: number of tracklets}`` over :data:`CAUSES` (zeros included)."""
    counts = dict.fromkeys(CAUSES, 0)
    for item in lost:
        counts[item['cause']] += 1
    return counts


def diagnose(records_a, records_b, attributes):
    """The whole comparison as a JSON-able dict: ``frames`` / ``tracklets`` counts, ``overall``
    (one bin row of every tracked frame), ``bins`` (per :data:`BINNINGS` key: its title and
    rows), ``lost`` (``a`` / ``b``: :func:`lost_tracklets`) and ``causes`` (their counts)."""
    pairs = pair_records(records_a, records_b)
    values = frame_values(pairs, attributes)
    lost = {'a': lost_tracklets(records_a), 'b': lost_tracklets(records_b)}
    return dict(frames=len(values['iou_a']), tracklets=len(tracklets_of(records_a)),
                overall=_bin_row('all', values['iou_a'], values['iou_b']),
                bins={b.key: dict(title=b.title, rows=bin_rows(values, b)) for b in BINNINGS},
                lost=lost, causes={k: cause_counts(v) for k, v in lost.items()})


def frame_attributes(frame_dataset, records):
    """``{frame_key: {points_in_box, occluded, truncated}}`` of the records' frames from a KITTI
    frame dataset (``get_labels(seq)``: :class:`~pcdet_sot.datasets.kitti.KittiTrackingDataset`)
    and its scans. A record whose ground truth is not its label's LiDAR box is an error: the
    results were made from other data than this dataset's."""
    if not hasattr(frame_dataset, 'get_labels'):
        raise ValueError(f'{frame_dataset.describe()} has no KITTI label fields (occluded, truncated): '
                         f'the diagnosis needs a KittiTrackingDataset config')
    by_frame = {}
    for rec in records:
        by_frame.setdefault((str(rec['seq']), int(rec['frame'])), []).append(rec)
    labels, out = {}, {}
    for (seq, frame), recs in sorted(by_frame.items()):
        if seq not in labels:
            labels[seq] = {(lb.track_id, lb.frame): lb for lb in frame_dataset.get_labels(seq)}
        scan = frame_dataset.get_points(seq, frame)
        for rec in recs:
            key = frame_key(rec)
            label = labels[seq].get((key[1], frame))
            if label is None:
                raise KeyError(f'{frame_dataset.describe()}: sequence {seq} has no label of object {key[1]} in '
                               f'frame {frame} (label_02/{seq}.txt): the results come from other data')
            if not np.allclose(label.box_lidar, rec['gt_box'], atol=1e-4):
                raise ValueError(f"{frame_dataset.describe()}: sequence {seq} object {key[1]} frame {frame}: the "
                                 f"results' ground truth {np.round(rec['gt_box'], 3).tolist()} is not the label's "
                                 f"{np.round(label.box_lidar, 3).tolist()}: the results come from other data")
            out[key] = dict(points_in_box=int(points_in_box(scan, label.box_lidar).sum()),
                            occluded=int(label.occluded), truncated=float(label.truncated))
    return out
