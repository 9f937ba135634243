"""Confidence intervals of Success / Precision by bootstrap over tracklets.

A class's Success pools the frames of its tracklets, and frames of one tracklet are far from
independent, so the unit resampled is the tracklet: each draw takes as many tracklets as the
class has, with replacement, pools their frames and recomputes Success and Precision. The 95%
interval is the 2.5 / 97.5 percentile of the draws (seeded, 1000 draws by default).

A difference between two trackers run on the same tracklets is resampled *paired*: one draw
picks tracklets and both trackers' frames of those tracklets, so the interval is that of the
difference itself, not of two independent numbers.

Each tracklet is reduced once to its counts of frames at or above every IoU threshold (at or
below every distance threshold) of :mod:`.metrics`, so a draw is one weighted sum.
"""
import numpy as np

from .metrics import precision_curve, success_curve

DRAWS = 1000
LEVEL = 0.95
SEED = 0


def _auc(fraction, thresholds):
    """Area x100 under curves ``(..., K)`` over ``thresholds (K,)``, the trapezoid rule of :mod:`.metrics`."""
    return np.sum(0.5 * (fraction[..., 1:] + fraction[..., :-1]) * np.diff(thresholds), axis=-1) * 100.0 / thresholds[-1]


def tracklet_counts(records):
    """Per tracklet of ``records`` (evaluator records of one class): ``keys`` (tracklet ids in
    order), ``frames (T,)``, ``success (T, S)`` and ``precision (T, P)`` counts of frames
    meeting each threshold, and the thresholds."""
    by_tracklet = {}
    for rec in records:
        entry = by_tracklet.setdefault(rec['tracklet'], ([], []))
        entry[0].append(rec['iou'])
        entry[1].append(rec['distance'])
    keys = sorted(by_tracklet)
    frames = np.array([len(by_tracklet[k][0]) for k in keys], dtype=np.float64)
    s_thr, p_thr, s_cnt, p_cnt = None, None, [], []
    for k, n in zip(keys, frames):
        s_thr, s_frac = success_curve(by_tracklet[k][0])
        p_thr, p_frac = precision_curve(by_tracklet[k][1])
        s_cnt.append(s_frac * n)
        p_cnt.append(p_frac * n)
    return {'keys': keys, 'frames': frames, 'success': np.array(s_cnt), 'precision': np.array(p_cnt),
            'success_thresholds': s_thr, 'precision_thresholds': p_thr}


def _weights(num_tracklets, draws, seed):
    """``(draws, T)`` how often each tracklet is picked in each draw."""
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, num_tracklets, size=(draws, num_tracklets))
    return np.stack([np.bincount(row, minlength=num_tracklets) for row in picks]).astype(np.float64)


def _scores(counts, weights):
    """``(draws,)`` Success and Precision of each weighted draw."""
    n = weights @ counts['frames']
    s = _auc((weights @ counts['success']) / n[:, None], counts['success_thresholds'])
    p = _auc((weights @ counts['precision']) / n[:, None], counts['precision_thresholds'])
    return s, p


def _interval(values, level):
    lo, hi = np.percentile(values, [50 * (1 - level), 50 * (1 + level)])
    return [float(lo), float(hi)]


def bootstrap_interval(records, draws=DRAWS, seed=SEED, level=LEVEL):
    """``{'success': [lo, hi], 'precision': [lo, hi], 'draws', 'seed', 'level', 'tracklets'}``
    for the pooled frames of ``records``."""
    if not records:
        raise ValueError('bootstrap_interval needs at least one frame record')
    counts = tracklet_counts(records)
    s, p = _scores(counts, _weights(len(counts['keys']), draws, seed))
    return {'success': _interval(s, level), 'precision': _interval(p, level), 'draws': int(draws),
            'seed': int(seed), 'level': float(level), 'tracklets': len(counts['keys'])}


def paired_difference(records_a, records_b, draws=DRAWS, seed=SEED, level=LEVEL):
    """Success / Precision of ``a`` minus ``b`` on the same tracklets, with the paired
    bootstrap interval of the difference.

    Returns:
        ``{'success': diff, 'precision': diff, 'success_interval': [lo, hi],
        'precision_interval': [lo, hi], 'tracklets': T, 'draws', 'seed', 'level'}``.
    Raises:
        ValueError when the two runs did not track the same tracklets with the same frames.
    """
    a, b = tracklet_counts(records_a), tracklet_counts(records_b)
    if a['keys'] != b['keys'] or not np.array_equal(a['frames'], b['frames']):
        raise ValueError(f'paired_difference needs the same tracklets and frames in both runs '
                         f'({len(a["keys"])} tracklets / {int(a["frames"].sum())} frames against '
                         f'{len(b["keys"])} / {int(b["frames"].sum())})')
    full = np.ones((1, len(a['keys'])))
    sa, pa = _scores(a, full)
    sb, pb = _scores(b, full)
    w = _weights(len(a['keys']), draws, seed)
    dsa, dpa = _scores(a, w)
    dsb, dpb = _scores(b, w)
    return {'success': float(sa[0] - sb[0]), 'precision': float(pa[0] - pb[0]),
            'success_interval': _interval(dsa - dsb, level), 'precision_interval': _interval(dpa - dpb, level),
            'tracklets': len(a['keys']), 'draws': int(draws), 'seed': int(seed), 'level': float(level)}


def add_intervals(summary, records, draws=DRAWS, seed=SEED, level=LEVEL):
    """Put ``success_interval`` / ``precision_interval`` into each present class of a
    :func:`~.metrics.summarize` dict and into its ``mean_by_frame`` (in place; returns it)."""
    by_class = {}
    for rec in records:
        by_class.setdefault(rec['category'], []).append(rec)
    for name, numbers in summary['classes'].items():
        if numbers['frames'] and name in by_class:
            ci = bootstrap_interval(by_class[name], draws, seed, level)
            numbers['success_interval'], numbers['precision_interval'] = ci['success'], ci['precision']
    if records:
        # tracklet ids are unique across classes in one evaluation, so the pooled resample is by tracklet too
        ci = bootstrap_interval(records, draws, seed, level)
        summary['mean_by_frame']['success_interval'] = ci['success']
        summary['mean_by_frame']['precision_interval'] = ci['precision']
    summary['bootstrap'] = {'draws': int(draws), 'seed': int(seed), 'level': float(level), 'unit': 'tracklet'}
    return summary


def format_intervals(summary):
    """One line per class (and the mean by frame) with the intervals of :func:`add_intervals`."""
    boot = summary.get('bootstrap')
    if boot is None:
        return ''
    rows = list(summary['classes'].items()) + [('mean by frame', summary['mean_by_frame'])]
    lines = [f"{int(boot['level'] * 100)}% intervals (bootstrap over tracklets, {boot['draws']} draws, "
             f"seed {boot['seed']}):"]
    for name, c in rows:
        if 'success_interval' in c:
            lines.append(f"  {name}: Success {c['success']:.2f} [{c['success_interval'][0]:.2f}, "
                         f"{c['success_interval'][1]:.2f}], Precision {c['precision']:.2f} "
                         f"[{c['precision_interval'][0]:.2f}, {c['precision_interval'][1]:.2f}]")
    return '\n'.join(lines)
