"""The one evaluation loop: one-pass tracking of whole tracklets (metrics: :mod:`.metrics`).

Each tracklet is tracked once from its first frame with a fresh tracker, never
re-initialised; the first frame is the given box and counts (IoU 1, distance 0). Every frame
gives one record::

    {'tracklet': int (index in the tracklet list), 'seq': str, 'obj_id': int,
     'category': str, 'frame': int, 'frame_index': int (position in the tracklet),
     'pred_box': [7 floats], 'gt_box': [7 floats], 'iou': float, 'distance': float,
     'status': 'init' | 'ok' | 'empty_search' | 'empty_template' | 'no_foreground',
     'score': float | None (the network's foreground score; None for baselines / fallbacks),
     'num_points': int (points in the frame's scan)}

An evaluation in which every scan is empty (no velodyne files for the split) is an error, not a
table of numbers computed on empty clouds.

Distributed: tracklets are sharded round-robin across ranks, the records are gathered and
merged by ``(tracklet, frame_index)``, each exactly once (a duplicate raises), so the summary
equals the single-process one whatever the world size.

``make_tracker()`` returns a fresh tracker (``init(points, box)``, ``track(points)``). When
it returns :class:`~pcdet_sot.tracking.online_tracker.OnlineTracker` objects and
``batch_size > 1``, up to ``batch_size`` tracklets advance together through one network
call per frame (:func:`~pcdet_sot.tracking.online_tracker.track_batch`). An
:class:`~pcdet_sot.tracking.oracle.OracleTracker` is given each frame's ground-truth box before
the step (oracle runs).
"""
import time
from collections import deque

import numpy as np
import tqdm

from ..utils.common_utils import get_dist_info, merge_results_dist, shard_indices
from .bootstrap import add_intervals
from .metrics import TrackingMetrics, frame_errors
from .online_tracker import OnlineTracker, track_batch
from .oracle import OracleTracker


class _Run:
    """One tracklet being tracked."""

    def __init__(self, index, tracklet, tracker):
        self.index, self.tracklet, self.tracker = index, tracklet, tracker
        self.pos = 0
        self.pred_boxes, self.statuses, self.scores, self.num_points = [], [], [], []

    @property
    def done(self):
        return self.pos >= len(self.tracklet)

    def records(self):
        gt = np.asarray(self.tracklet.boxes, dtype=np.float64).reshape(-1, 7)
        pred = np.stack(self.pred_boxes)
        ious, distances = frame_errors(pred, gt)
        t = self.tracklet
        return [{'tracklet': self.index, 'seq': str(t.seq), 'obj_id': int(t.obj_id),
                 'category': str(t.category), 'frame': int(t.frames[k]), 'frame_index': k,
                 'pred_box': [float(v) for v in pred[k]], 'gt_box': [float(v) for v in gt[k]],
                 'iou': float(ious[k]), 'distance': float(distances[k]),
                 'status': self.statuses[k], 'score': self.scores[k], 'num_points': self.num_points[k]}
                for k in range(len(t))]


def _step(runs, points_list, batched):
    if batched:
        return track_batch([r.tracker for r in runs], points_list)
    return [r.tracker.track(p) for r, p in zip(runs, points_list)]


def track_tracklets(make_tracker, frame_dataset, tracklets, indices=None, batch_size=1,
                    show_pbar=True, timing=None, label='tracking'):
    """Track ``tracklets[i]`` for ``i`` in ``indices`` (default all); returns their records.

    ``label``: the progress bar's text. ``timing``: optional dict that receives ``track_seconds`` (time inside ``track``, data
    loading excluded) and ``track_frames`` (frames tracked after the first).
    """
    indices = list(range(len(tracklets))) if indices is None else list(indices)
    if batch_size < 1:
        raise ValueError(f'batch_size must be >= 1, got {batch_size}')
    queue, active, records = deque(indices), [], []
    track_seconds, track_frames = 0.0, 0
    pbar = tqdm.tqdm(total=sum(len(tracklets[i]) for i in indices), desc=label, leave=False,
                     dynamic_ncols=True, disable=not show_pbar)
    while queue or active:
        while queue and len(active) < batch_size:
            i = queue.popleft()
            tracklet = tracklets[i]
            if len(tracklet) == 0:
                raise ValueError(f'tracklet {i} ({tracklet.seq}, object {tracklet.obj_id}) has no frames')
            run = _Run(i, tracklet, make_tracker())
            points = frame_dataset.get_points(tracklet.seq, tracklet.frames[0])
            run.pred_boxes.append(np.asarray(run.tracker.init(points, tracklet.boxes[0]), dtype=np.float64))
            run.num_points.append(len(points))
            run.statuses.append('init')
            run.scores.append(None)
            run.pos = 1
            pbar.update()
            if run.done:
                records.extend(run.records())
            else:
                active.append(run)
        if not active:
            continue
        points_list = [frame_dataset.get_points(r.tracklet.seq, r.tracklet.frames[r.pos]) for r in active]
        for run in active:   # oracle runs (tracking/oracle.py) get the frame's ground truth first
            if isinstance(run.tracker, OracleTracker):
                run.tracker.see_ground_truth(run.tracklet.boxes[run.pos])
        batched = batch_size > 1 and all(isinstance(r.tracker, OnlineTracker) for r in active)
        t0 = time.perf_counter()
        boxes = _step(active, points_list, batched)
        track_seconds += time.perf_counter() - t0
        track_frames += len(active)
        for run, box, points in zip(active, boxes, points_list):
            run.pred_boxes.append(np.asarray(box, dtype=np.float64).reshape(7))
            run.num_points.append(len(points))
            run.statuses.append(getattr(run.tracker, 'last_status', None) or 'ok')
            run.scores.append(getattr(run.tracker, 'last_score', None))
            run.pos += 1
        pbar.update(len(active))
        still = []
        for run in active:
            if run.done:
                records.extend(run.records())
            else:
                still.append(run)
        active = still
    pbar.close()
    if timing is not None:
        timing['track_seconds'] = timing.get('track_seconds', 0.0) + track_seconds
        timing['track_frames'] = timing.get('track_frames', 0) + track_frames
    return sorted(records, key=_record_key)


def _record_key(record):
    return record['tracklet'], record['frame_index']


def summarize_records(records, class_names=()):
    """Success/Precision per class and the two means (``metrics.summarize``'s dict)."""
    metrics = TrackingMetrics(class_names)
    by_class = {}
    for rec in records:
        by_class.setdefault(rec['category'], ([], []))
        by_class[rec['category']][0].append(rec['iou'])
        by_class[rec['category']][1].append(rec['distance'])
    for name, (ious, distances) in by_class.items():
        metrics.add(name, ious, distances)
    return metrics.summary()


def progress_label(class_names=(), tracker_name=None):
    """``'tracking Car with PillarTrack'``: what the evaluation's progress bar says."""
    return ' '.join(['tracking', '/'.join(class_names) or 'objects'] + ([f'with {tracker_name}'] if tracker_name else []))


def evaluate(make_tracker, frame_dataset, tracklets, class_names=(), batch_size=1, show_pbar=True,
             logger=None, tracker_name=None):
    """One-pass evaluation, sharded across ranks when torch.distributed is initialised.

    The progress bar reads ``tracking <classes> with <tracker_name>``.

    Returns ``(records, summary, timing)`` on every rank: all records of all tracklets in
    single-process order, :func:`summarize_records` of them with the 95% bootstrap intervals of
    :func:`~.bootstrap.add_intervals` (``success_interval`` / ``precision_interval`` per class and
    by frame), and ``timing`` with this rank's
    ``track_seconds`` / ``track_frames`` / ``fps`` (frames per second inside ``track``).
    """
    rank, world_size = get_dist_info()
    mine = shard_indices(len(tracklets), rank, world_size)
    timing = {}
    local = track_tracklets(make_tracker, frame_dataset, tracklets, mine, batch_size=batch_size,
                            show_pbar=show_pbar and rank == 0, timing=timing,
                            label=progress_label(class_names, tracker_name))
    records = merge_results_dist(local, key=_record_key) if world_size > 1 else local
    expected = sum(len(t) for t in tracklets)
    if len(records) != expected:
        raise RuntimeError(f'evaluation produced {len(records)} frame records, expected {expected}')
    if records and not any(rec['num_points'] for rec in records):
        raise ValueError(f'no scans to evaluate on: all {expected} frames of the {len(tracklets)} tracklets of '
                         f'{frame_dataset.describe()} have empty point clouds (are the velodyne scans there?)')
    summary = add_intervals(summarize_records(records, class_names), records)
    timing['fps'] = (timing['track_frames'] / timing['track_seconds']) if timing.get('track_seconds') else None
    if logger is not None:
        logger.info(f'tracked {len(tracklets)} tracklets, {expected} frames'
                    + (f' on {world_size} ranks' if world_size > 1 else ''))
    return records, summary, timing


def fallback_counts(records):
    """How many frames each status accounts for (diagnostics for the log)."""
    counts = {}
    for rec in records:
        counts[rec['status']] = counts.get(rec['status'], 0) + 1
    return counts
