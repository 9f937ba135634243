"""One-pass evaluation metrics of 3D single-object tracking: Success and Precision.

Per frame, the 3D IoU and the centre distance (L2, metres) between the predicted and the
ground-truth box. The caller passes every frame of a tracklet, the first one included (it
counts as IoU 1, distance 0, since the tracker starts from the ground truth).

- Success: area under "fraction of frames with IoU >= t" over t = 0, 0.05, ..., 1 (k / 20),
  trapezoid rule, x100.
- Precision: area under "fraction of frames with distance <= d" over d = 0, 0.1, ..., 2 m
  (k / 10), trapezoid rule, x100 / 2.

The thresholds are the float64 numbers nearest to those decimals (``k / 20``, ``k / 10``), so an
IoU of exactly 0.15 or a distance of exactly 0.7 m counts at its threshold. ``np.linspace``
would give 0.15000000000000002 and 0.7000000000000001 instead.

Difference from Open3DSOT's ``utils/metrics.py`` (``TorchSuccess`` / ``TorchPrecision``, the
community's numbers): it compares the values with ``torch.linspace`` float32 thresholds.
Away from the thresholds both give the same numbers (to float32 rounding of the area). At exact
decimal ties fed as float32 (``torch.tensor`` of Python floats, as Open3DSOT does), it misses
the Success threshold 0.45 (an IoU of exactly 0.45 does not count there: its float32 threshold
is 0.45000002) and no Precision threshold; fed float64 values, it misses the Success
thresholds 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.45, 0.55, 0.6, 0.8, 0.85 and the Precision
thresholds 0.7, 1.3, 1.4, 1.8, 1.9 m. Ours misses none. ``tests/test_metrics_parity.py``
checks these statements against the reference file.

Frames of all tracklets of a class are pooled. "Mean by frame" pools the frames of all
classes; "mean by class" averages the per-class numbers. A class without frames is reported
as missing (None) and left out of both means.
"""
import numpy as np

from pcdet_sot.utils.iou3d import boxes_iou3d

SUCCESS_THRESHOLDS = np.arange(21) / 20.0    # exact decimals, not np.linspace (see above)
PRECISION_THRESHOLDS = np.arange(21) / 10.0


def _as_frame_values(values, name, upper=None):
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of per-frame values, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty: Success/Precision need at least one frame")
    bad = ~np.isfinite(arr) | (arr < 0) | ((arr > upper) if upper is not None else False)
    if bad.any():
        i = int(np.argmax(bad))
        valid = f"[0, {upper}]" if upper is not None else "[0, inf)"
        raise ValueError(f"{name}[{i}] = {arr[i]} is outside {valid}")
    return arr


def _trapezoid(y, x):
    # np.trapz became np.trapezoid in numpy 2.0; the rule itself is one line.
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def success_curve(ious):
    """``(thresholds (21,), fraction of frames with IoU >= threshold (21,))``."""
    ious = _as_frame_values(ious, 'ious', upper=1.0)
    fraction = (ious[None, :] >= SUCCESS_THRESHOLDS[:, None]).mean(axis=1)
    return SUCCESS_THRESHOLDS, fraction


def precision_curve(distances):
    """``(thresholds (21,), fraction of frames with distance <= threshold (21,))``."""
    distances = _as_frame_values(distances, 'distances')
    fraction = (distances[None, :] <= PRECISION_THRESHOLDS[:, None]).mean(axis=1)
    return PRECISION_THRESHOLDS, fraction


def success_auc(ious):
    """Success in [0, 100] of the pooled per-frame IoUs."""
    thresholds, fraction = success_curve(ious)
    return _trapezoid(fraction, thresholds) * 100.0 / thresholds[-1]


def precision_auc(distances):
    """Precision in [0, 100] of the pooled per-frame centre distances (metres)."""
    thresholds, fraction = precision_curve(distances)
    return _trapezoid(fraction, thresholds) * 100.0 / thresholds[-1]


def frame_errors(pred_boxes, gt_boxes):
    """Per-frame ``(3D IoU (N,), centre distance (N,))`` of aligned ``(N, 7)`` box arrays."""
    ious = boxes_iou3d(pred_boxes, gt_boxes)  # validates both shapes
    pred = np.asarray(pred_boxes, dtype=np.float64)
    gt = np.asarray(gt_boxes, dtype=np.float64)
    distances = np.linalg.norm(pred[:, :3] - gt[:, :3], axis=1)
    return ious, distances


def _class_numbers(ious, distances):
    if len(ious) == 0:
        return {'success': None, 'precision': None, 'frames': 0}
    return {'success': success_auc(ious), 'precision': precision_auc(distances),
            'frames': int(len(ious))}


def summarize(per_class, class_names=()):
    """Success/Precision per class and across classes.

    ``per_class``: ``{class_name: {'ious': (N,), 'distances': (N,)}}``, each the pooled frames
    of that class. ``class_names``: classes that must appear in the result even without
    frames (they are reported as missing).

    Returns ``{'classes': {name: {'success', 'precision', 'frames'}}, 'missing': [names],
    'mean_by_frame': {'success', 'precision', 'frames'}, 'mean_by_class': {'success',
    'precision', 'classes'}}``; a missing class has ``None`` for success and precision, and
    both means are ``None`` when every class is missing.
    """
    names = list(class_names) + [name for name in per_class if name not in class_names]
    classes, pooled_ious, pooled_distances = {}, [], []
    for name in names:
        entry = per_class.get(name, {'ious': [], 'distances': []})
        ious = np.asarray(entry['ious'], dtype=np.float64).reshape(-1)
        distances = np.asarray(entry['distances'], dtype=np.float64).reshape(-1)
        if ious.shape != distances.shape:
            raise ValueError(f"class {name!r}: {ious.size} ious but {distances.size} distances")
        classes[name] = _class_numbers(ious, distances)
        pooled_ious.append(ious)
        pooled_distances.append(distances)

    present = [numbers for numbers in classes.values() if numbers['frames'] > 0]
    by_frame = _class_numbers(np.concatenate(pooled_ious) if names else np.zeros(0),
                              np.concatenate(pooled_distances) if names else np.zeros(0))
    by_class = {
        'success': float(np.mean([c['success'] for c in present])) if present else None,
        'precision': float(np.mean([c['precision'] for c in present])) if present else None,
        'classes': len(present),
    }
    return {'classes': classes,
            'missing': [name for name, c in classes.items() if c['frames'] == 0],
            'mean_by_frame': by_frame,
            'mean_by_class': by_class}


class TrackingMetrics:
    """Accumulates per-frame errors by class; ``summary()`` gives :func:`summarize`'s dict.

    ``class_names``: the classes the evaluation asks for; any without frames at the end is
    reported as missing.
    """

    def __init__(self, class_names=()):
        self.class_names = list(class_names)
        self._ious = {name: [] for name in self.class_names}
        self._distances = {name: [] for name in self.class_names}

    def add(self, class_name, ious, distances):
        """Add the frames of one tracklet (or any batch of frames) of ``class_name``."""
        ious = np.atleast_1d(np.asarray(ious, dtype=np.float64))
        distances = np.atleast_1d(np.asarray(distances, dtype=np.float64))
        if ious.ndim != 1 or ious.shape != distances.shape:
            raise ValueError(f"class {class_name!r}: ious {ious.shape} and distances "
                             f"{distances.shape} must be 1-D arrays of the same length")
        if len(ious):
            _as_frame_values(ious, 'ious', upper=1.0)
            _as_frame_values(distances, 'distances')
        self._ious.setdefault(class_name, []).append(ious)
        self._distances.setdefault(class_name, []).append(distances)

    def add_boxes(self, class_name, pred_boxes, gt_boxes):
        """Add frames given as aligned ``(N, 7)`` predicted and ground-truth boxes."""
        self.add(class_name, *frame_errors(pred_boxes, gt_boxes))

    def summary(self):
        per_class = {name: {'ious': np.concatenate(self._ious[name]) if self._ious[name] else [],
                            'distances': (np.concatenate(self._distances[name])
                                          if self._distances[name] else [])}
                     for name in self._ious}
        return summarize(per_class, self.class_names)


def format_table(summary):
    """A text table of :func:`summarize`'s result (one row per class, then the two means)."""
    def number(value):
        return f"{value:9.2f}" if value is not None else f"{'missing':>9s}"

    rows = [(name, c['success'], c['precision'], str(c['frames']))
            for name, c in summary['classes'].items()]
    by_class, by_frame = summary['mean_by_class'], summary['mean_by_frame']
    rows.append(('mean by class', by_class['success'], by_class['precision'],
                 f"{by_class['classes']} classes"))
    rows.append(('mean by frame', by_frame['success'], by_frame['precision'], str(by_frame['frames'])))
    width = max(len('class'), *(len(r[0]) for r in rows))
    lines = [f"{'class':<{width}s}  {'Success':>9s}  {'Precision':>9s}  {'frames':>10s}"]
    lines.append('-' * len(lines[0]))
    for i, (name, success, precision, frames) in enumerate(rows):
        if i == len(rows) - 2:
            lines.append('-' * len(lines[0]))
        lines.append(f"{name:<{width}s}  {number(success)}  {number(precision)}  {frames:>10s}")
    return '\n'.join(lines)
