"""Ego poses estimated from a KITTI tracking label file alone (no oxts).

Static objects keep their place in the world, so between two frames their LiDAR-frame
positions differ by the sensor's own motion, a rigid 2-D transform. Only vehicles vote
(``PEOPLE_VOTE`` = 0): people cross in groups, and ten walkers in step (KITTI 0016) are a rigid
motion that, with a slight turn, also fits three parked cars close together.

1. Which labels stand still: for each frame ``k`` and the tracks in both ``k`` and
   ``k + BASELINE`` (1 s; a walker moves 1.4 m), RANSAC: each pair of tracks (and each track
   with its heading) proposes a transform, the one with the largest vote of inliers (residual
   < ``INLIER_DISTANCE`` and < ``INLIER_HEADING``) wins, then a Kabsch-2D refit on its inliers.
   A fit with a vote of ``MIN_INLIERS`` marks its inlier tracks still in frames ``k .. k + BASELINE``.
2. The same RANSAC + refit for every step ``k-1 -> k`` over the still labels, chained into poses.
3. A track moving faster than ``MAX_STATIC_SPEED`` in that world (over ``SPEED_WINDOW`` frames
   either side) is dropped and the steps refitted, while that finds more (``SCREEN_PASSES``).

A step with a vote below ``MIN_INLIERS`` (three static vehicles), or an implausible one, is
unfitted; up to ``MAX_GAP`` of them in a row are bridged with the mean of the fitted steps
beside them, a longer run gives no poses: :attr:`LabelPoses.reason` names the file, frames and
why, and the caller keeps the scenery fixed to the sensor.

Poses as :func:`.oxts.lidar_planar_poses` gives them: ``(F, 4)`` ``[x, y, z, yaw]`` of the LiDAR
in the first frame's LiDAR frame. Label heights are too noisy to chain, so ``z`` is 0 (the
replay's scenery follows each frame's fitted ground).
"""
import itertools
from dataclasses import dataclass, field

import numpy as np

from ..kitti.reader import KittiFormatError, label_frames, read_calib, read_tracking_labels
from .scene import FRAME_DT

INLIER_DISTANCE = 0.3               # m, position residual of a static track between two frames
INLIER_HEADING = np.radians(15.0)   # heading residual of a static track
MIN_PAIR_SPAN = 1.0                 # m, two tracks this close give no rotation
MIN_INLIERS = 3.0                   # static vote needed in a fitted step (three vehicles)
PEOPLE = ('Pedestrian', 'Person_sitting', 'Cyclist')
PEOPLE_VOTE = 0.0                   # a person's vote: none, people walk in groups (KITTI 0016, 0017)
BASELINE = 10                       # frames (1 s) between the frames of the moving-object check
MAX_GAP = 3                         # steps in a row without a fit that are bridged (constant motion)
MAX_STATIC_SPEED = 0.5              # m/s in the world: faster labels are moving there
STATIC_SLACK = 0.2                  # m of label noise allowed on top of that
SPEED_WINDOW = 5                    # frames either side over which a track's speed is measured
SCREEN_PASSES = 4                   # step 2 repeated while it finds more moving labels
MAX_STEP = 4.0                      # m per frame (144 km/h): more is no ego motion
MAX_TURN = np.radians(20.0)         # per frame


@dataclass
class LabelPoses:
    """``poses`` (F, 4) ``[x, y, z, yaw]`` or None (see ``reason``); ``inliers`` (F - 1,) static
    tracks of each step ``k-1 -> k``; ``static`` (L,) bool per label (file order, no DontCare)."""
    poses: np.ndarray = None
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    static: np.ndarray = None
    reason: str = None


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _apply(theta, t, xy):
    """``xy (..., N, 2)`` rotated by ``theta (...)`` and shifted by ``t (..., 2)``."""
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1) + t[..., None, :]


def kabsch_2d(src, dst, weight=None):
    """Least-squares rigid ``(theta, t (2,))`` with ``R(theta) src + t ~ dst``, both ``(N, 2)``
    (``weight (N,)``: per row, default 1)."""
    w = np.ones(src.shape[0]) if weight is None else np.asarray(weight, np.float64)
    cs, cd = w @ src / w.sum(), w @ dst / w.sum()
    a, b = (src - cs) * w[:, None], dst - cd
    theta = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
    return theta, cd - _apply(np.array(theta), np.zeros(2), cs[None])[0]


def _hypotheses(src, dst, src_yaw, dst_yaw):
    """``(H,)`` angles and ``(H, 2)`` shifts proposed by every track (its heading) and every
    pair of tracks at least ``MIN_PAIR_SPAN`` apart whose distance agrees in both frames."""
    theta = [_wrap(dst_yaw - src_yaw)]
    i, j = np.triu_indices(src.shape[0], 1)
    ds, dd = src[j] - src[i], dst[j] - dst[i]
    ls, ld = np.linalg.norm(ds, axis=1), np.linalg.norm(dd, axis=1)
    ok = (ls > MIN_PAIR_SPAN) & (np.abs(ls - ld) < 2 * INLIER_DISTANCE)
    i, j = i[ok], j[ok]
    theta.append(np.arctan2(dd[ok, 1], dd[ok, 0]) - np.arctan2(ds[ok, 1], ds[ok, 0]))
    anchor = np.concatenate([np.arange(src.shape[0]), i])
    theta = _wrap(np.concatenate(theta))
    t = dst[anchor] - _apply(theta, np.zeros((theta.size, 2)), src[anchor][:, None])[:, 0]
    return theta, t


def _residuals(theta, t, src, dst, src_yaw, dst_yaw):
    pos = np.linalg.norm(_apply(theta, t, src) - dst, axis=-1)
    return pos, np.abs(_wrap(dst_yaw - src_yaw - np.asarray(theta)[..., None]))


def fit_step(src, dst, src_yaw, dst_yaw, vote=None):
    """Robust rigid transform from frame ``k`` coordinates to frame ``k-1`` coordinates.

    Args:
        src, dst (N, 2): one track per row, its LiDAR-frame position in frames ``k`` and ``k-1``;
        src_yaw, dst_yaw (N,): its headings; vote (N,): its weight in the vote and the refit.
    Returns:
        ``(theta, t (2,), inliers (N,) bool)``; no inliers when N is 0.
    """
    if src.shape[0] == 0:
        return 0.0, np.zeros(2), np.zeros(0, bool)
    vote = np.ones(src.shape[0]) if vote is None else vote
    theta, t = _hypotheses(src, dst, src_yaw, dst_yaw)
    pos, head = _residuals(theta, t, src[None], dst[None], src_yaw[None], dst_yaw[None])
    inl = (pos < INLIER_DISTANCE) & (head < INLIER_HEADING)
    score = inl @ vote - np.where(inl, pos, 0.0).sum(1) / (INLIER_DISTANCE * (src.shape[0] + 1))
    best = inl[int(np.argmax(score))]
    for _ in range(2):  # refit on the inliers, then take the inliers of the refit
        theta, t = kabsch_2d(src[best], dst[best], vote[best])
        pos, head = _residuals(theta, t, src, dst, src_yaw, dst_yaw)
        new = (pos < INLIER_DISTANCE) & (head < INLIER_HEADING)
        if new @ vote < best @ vote:
            break
        best = new
    return float(theta), t, best


def _still(by_frame, xy, yaw, vote):
    """``(L,)`` bool: labels of the tracks that are inliers of a fit between frames ``k`` and
    ``k + BASELINE`` (a walker moves 1.4 m there, far outside ``INLIER_DISTANCE``) whose vote
    reaches ``MIN_INLIERS``, in those frames and the frames between."""
    still = np.zeros(xy.shape[0], bool)
    base = min(BASELINE, len(by_frame) - 1)  # a shorter sequence: its first and last frames
    for k in range(len(by_frame) - base):
        later = by_frame[k + base]
        tids = [tid for tid, i in by_frame[k].items() if tid in later and vote[i] > 0]
        cur, old = (np.array([f[t] for t in tids], np.int64) for f in (later, by_frame[k]))
        inl = fit_step(xy[cur], xy[old], yaw[cur], yaw[old], vote[cur])[2]
        if inl @ vote[cur] >= MIN_INLIERS:  # still at both ends: still in between too
            for tid in np.array(tids)[inl]:
                still[[by_frame[j][tid] for j in range(k, k + base + 1) if tid in by_frame[j]]] = True
    return still


def _chain(steps):
    """``(F - 1, 3)`` steps ``[theta, tx, ty]`` (frame k -> frame k-1) -> ``(F, 4)`` poses."""
    poses = np.zeros((steps.shape[0] + 1, 4))
    for k, (theta, tx, ty) in enumerate(steps, 1):
        yaw = poses[k - 1, 3]
        poses[k, :2] = poses[k - 1, :2] + _apply(np.array(yaw), np.zeros(2), np.array([[tx, ty]]))[0]
        poses[k, 3] = _wrap(yaw + theta)
    return poses


def _moving(frames, tracks, xy, poses):
    """``(L,)`` bool: labels whose track moves faster than ``MAX_STATIC_SPEED`` in the world of
    ``poses`` around their frame."""
    world = _apply(poses[frames, 3], poses[frames, :2], xy[:, None])[:, 0]
    moving = np.zeros(frames.size, bool)
    for tid in np.unique(tracks):
        idx = np.flatnonzero(tracks == tid)
        idx = idx[np.argsort(frames[idx])]
        f = frames[idx]
        lo = np.searchsorted(f, f - SPEED_WINDOW)
        hi = np.searchsorted(f, f + SPEED_WINDOW, side='right') - 1
        span = (f[hi] - f[lo]) * FRAME_DT
        dist = np.linalg.norm(world[idx[hi]] - world[idx[lo]], axis=1)
        moving[idx] = dist > MAX_STATIC_SPEED * span + STATIC_SLACK
    return moving


def _fit_all(by_frame, xy, yaw, vote, usable):
    """Fit every step over the usable labels; ``(steps (F-1, 3), inliers (F-1,), static (L,), problem)``."""
    n = len(by_frame) - 1
    steps, counts, static = np.zeros((n, 3)), np.zeros(n, np.int64), np.zeros(xy.shape[0], bool)
    problems = [None] * n
    for k in range(1, n + 1):
        prev = {tid: i for tid, i in by_frame[k - 1].items() if usable[i]}
        pairs = [(i, prev[tid]) for tid, i in by_frame[k].items() if usable[i] and tid in prev]
        cur, old = (np.array(c, np.int64) for c in zip(*pairs)) if pairs else (np.zeros(0, np.int64),) * 2
        theta, t, inl = fit_step(xy[cur], xy[old], yaw[cur], yaw[old], vote[cur])
        counts[k - 1] = inl.sum()
        if inl @ vote[cur] < MIN_INLIERS:
            both = len(by_frame[k].keys() & by_frame[k - 1].keys())
            problems[k - 1] = (f'frame {k - 1} -> {k}: vote {inl @ vote[cur]:g} of static tracks, need '
                               f'{MIN_INLIERS:g} ({both} tracks in both frames, {len(pairs)} of them vehicles '
                               f'still over {BASELINE} frames)')
        elif np.hypot(*t) > MAX_STEP or abs(theta) > MAX_TURN:
            problems[k - 1] = (f'frame {k - 1} -> {k}: implausible ego step of {np.hypot(*t):.1f} m, '
                               f'{np.degrees(theta):.1f} deg')
        else:
            steps[k - 1] = [theta, *t]
            static[cur[inl]] = static[old[inl]] = True
    return steps, counts, static, _bridge(steps, problems)


def _bridge(steps, problems):
    """Fill runs of at most ``MAX_GAP`` unfitted steps (``problems[k]`` not None) in place with
    the mean of the fitted steps beside them; the problem of the first longer run, or None."""
    n = len(problems)
    for bad, run in itertools.groupby(range(n), lambda j: problems[j] is not None):
        if not bad:
            continue
        k, end = (run := list(run))[0], run[-1]
        if end - k + 1 > MAX_GAP or end - k + 1 == n:
            left = sum(p is not None for p in problems[end + 1:])
            return (f'{problems[k]}; {end - k + 1} unfitted steps in a row up to frame {end + 1} (at most '
                    f'{MAX_GAP} are bridged){f", {left} more unfitted steps later" if left else ""}')
        steps[k:end + 1] = np.mean([steps[j] for j in (k - 1, end + 1) if 0 <= j < n], axis=0)
    return None


def label_ego_poses(label_file, calib, num_frames=None):
    """:class:`LabelPoses` of frames ``0 .. num_frames - 1`` (default: up to the last line of
    ``label_file``) from its static objects; ``calib``: a Calibration or its file. A track
    labelled twice in a frame, or a frame beyond ``num_frames``: KittiFormatError naming both."""
    if not hasattr(calib, 'tr_velo_to_cam'):
        calib = read_calib(calib)
    labels = read_tracking_labels(label_file, calib)
    frames = np.array([lb.frame for lb in labels], np.int64)
    tracks = np.array([lb.track_id for lb in labels], np.int64)
    boxes = np.array([lb.box_lidar for lb in labels], np.float64).reshape(-1, 7)
    if num_frames is None:
        num_frames = max(label_frames(label_file), default=-1) + 1
    if frames.size and (frames.min() < 0 or frames.max() >= num_frames):
        raise KittiFormatError(f'{label_file}: frame {int(frames.min() if frames.min() < 0 else frames.max())} '
                               f'outside 0..{num_frames - 1}')
    by_frame = [{} for _ in range(num_frames)]
    for i, (f, tid) in enumerate(zip(frames, tracks)):
        if tid in by_frame[f]:
            raise KittiFormatError(f'{label_file}, frame {f}: track {tid} labelled twice')
        by_frame[f][tid] = i
    if num_frames < 2:
        return LabelPoses(np.zeros((num_frames, 4)), np.zeros(0, np.int64), np.zeros(frames.size, bool))
    vote = np.array([PEOPLE_VOTE if lb.type in PEOPLE else 1.0 for lb in labels]).reshape(-1)
    usable = _still(by_frame, boxes[:, :2], boxes[:, 6], vote)
    steps, counts, static, problem = _fit_all(by_frame, boxes[:, :2], boxes[:, 6], vote, usable)
    for _ in range(SCREEN_PASSES):  # drop what moves in the world of the last fit, refit
        if problem is not None:
            break
        moving = _moving(frames, tracks, boxes[:, :2], _chain(steps))
        if not (usable & moving).any():
            break
        usable &= ~moving
        steps, counts, static, problem = _fit_all(by_frame, boxes[:, :2], boxes[:, 6], vote, usable)
    if problem is not None:
        return LabelPoses(None, counts, static, f'{label_file}: {problem}')
    return LabelPoses(_chain(steps), counts, static)
