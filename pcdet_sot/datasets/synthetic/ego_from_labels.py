"""Ego poses estimated from a KITTI tracking label file alone (no oxts).

Static objects (parked cars, standing people) keep their place in the world, so between two
consecutive frames their LiDAR-frame positions differ by the sensor's own motion: a rigid 2-D
transform. For every step ``k-1 -> k`` over the tracks labelled in both frames:

1. RANSAC: each pair of tracks (and each single track with its heading) proposes a transform;
   the proposal with most inliers (position residual < ``INLIER_DISTANCE``, heading residual
   < ``INLIER_HEADING``) wins, then a least-squares 2-D Kabsch refit on its inliers.
2. Chaining the steps gives first poses; in that world frame a track whose labels move more
   than a slow walk (``MAX_STATIC_SPEED``, over a window of ``SPEED_WINDOW`` frames either side)
   is moving there, and is dropped from the step; what is left is refitted (1. again), and
   this is repeated (at most ``SCREEN_PASSES`` times) while it finds more moving labels.

Traffic is fast enough to be an outlier of step 1; slow walkers (a pedestrian moves 14 cm per
frame) can pass it, and step 2 removes them. A step left with fewer than ``MIN_INLIERS``
static tracks, or an implausible one, is unfitted; up to ``MAX_GAP`` unfitted steps in a row
are bridged with the mean of the fitted steps beside them (0.3 s at 10 Hz), a longer run gives
no poses: :attr:`LabelPoses.reason` says which frames and why, and the caller falls back to
scenery fixed to the sensor.

The poses have the form of :func:`.oxts.lidar_planar_poses`: ``(F, 4)`` ``[x, y, z, yaw]`` of
the LiDAR in the first frame's LiDAR frame (frame 0 is ``[0, 0, 0, 0]``). Label heights are
too noisy to chain (their drift would lift the scenery off the road), so ``z`` is 0 and the
replay's scenery follows each frame's fitted ground.
"""
from dataclasses import dataclass, field

import numpy as np

from ..kitti.reader import KittiFormatError, read_calib, read_tracking_labels
from .scene import FRAME_DT

INLIER_DISTANCE = 0.3               # m, position residual of a static track between two frames
INLIER_HEADING = np.radians(15.0)   # heading residual of a static track
MIN_PAIR_SPAN = 1.0                 # m, two tracks this close give no rotation
MIN_INLIERS = 3                     # static tracks needed in a fitted step
MAX_GAP = 3                         # steps in a row without a fit that are bridged (constant motion)
MAX_STATIC_SPEED = 0.5              # m/s in the world: faster labels are moving there
STATIC_SLACK = 0.2                  # m of label noise allowed on top of that
SPEED_WINDOW = 5                    # frames either side over which a track's speed is measured
SCREEN_PASSES = 4                   # step 2 repeated while it finds more moving labels
MAX_STEP = 4.0                      # m per frame (144 km/h): more is no ego motion
MAX_TURN = np.radians(20.0)         # per frame


@dataclass
class LabelPoses:
    """Result of :func:`label_ego_poses`.

    ``poses`` (F, 4) ``[x, y, z, yaw]`` or None (no fit: see ``reason``); ``inliers`` (F - 1,)
    static tracks used in each step ``k-1 -> k`` (as far as the fit got); ``static`` (L,) bool,
    per label of the file (DontCare skipped, file order): used in its step as a static object.
    """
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


def kabsch_2d(src, dst):
    """Least-squares rigid ``(theta, t (2,))`` with ``R(theta) src + t ~ dst``, both ``(N, 2)``."""
    cs, cd = src.mean(0), dst.mean(0)
    a, b = src - cs, dst - cd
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


def fit_step(src, dst, src_yaw, dst_yaw):
    """Robust rigid transform from frame ``k`` coordinates to frame ``k-1`` coordinates.

    Args:
        src, dst (N, 2): one track per row, its LiDAR-frame position in frames ``k`` and ``k-1``;
        src_yaw, dst_yaw (N,): its headings.
    Returns:
        ``(theta, t (2,), inliers (N,) bool)``; no inliers when N is 0.
    """
    if src.shape[0] == 0:
        return 0.0, np.zeros(2), np.zeros(0, bool)
    theta, t = _hypotheses(src, dst, src_yaw, dst_yaw)
    pos, head = _residuals(theta, t, src[None], dst[None], src_yaw[None], dst_yaw[None])
    inl = (pos < INLIER_DISTANCE) & (head < INLIER_HEADING)
    score = inl.sum(1) - np.where(inl, pos, 0.0).sum(1) / (INLIER_DISTANCE * (src.shape[0] + 1))
    best = inl[int(np.argmax(score))]
    for _ in range(2):  # refit on the inliers, then take the inliers of the refit
        theta, t = kabsch_2d(src[best], dst[best])
        pos, head = _residuals(theta, t, src, dst, src_yaw, dst_yaw)
        new = (pos < INLIER_DISTANCE) & (head < INLIER_HEADING)
        if new.sum() < best.sum():
            break
        best = new
    return float(theta), t, best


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


def _fit_all(by_frame, xy, yaw, usable):
    """Fit every step over the usable labels; ``(steps (F-1, 3), inliers (F-1,), static (L,), problem)``."""
    n = len(by_frame) - 1
    steps, counts, static = np.zeros((n, 3)), np.zeros(n, np.int64), np.zeros(xy.shape[0], bool)
    problems = [None] * n
    for k in range(1, n + 1):
        prev = {tid: i for tid, i in by_frame[k - 1].items() if usable[i]}
        pairs = [(i, prev[tid]) for tid, i in by_frame[k].items() if usable[i] and tid in prev]
        cur, old = (np.array(c, np.int64) for c in zip(*pairs)) if pairs else (np.zeros(0, np.int64),) * 2
        theta, t, inl = fit_step(xy[cur], xy[old], yaw[cur], yaw[old])
        counts[k - 1] = inl.sum()
        if counts[k - 1] < MIN_INLIERS:
            problems[k - 1] = (f'frame {k - 1} -> {k}: {counts[k - 1]} static tracks ({len(pairs)} tracks in '
                               f'both frames), need {MIN_INLIERS}')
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
    n, k = len(problems), 0
    while k < n:
        if problems[k] is None:
            k += 1
            continue
        end = k
        while end + 1 < n and problems[end + 1] is not None:
            end += 1
        if end - k + 1 > MAX_GAP or (k == 0 and end == n - 1):
            left = sum(p is not None for p in problems[end + 1:])
            return (f'{problems[k]}; {end - k + 1} unfitted steps in a row up to frame {end + 1} (at most '
                    f'{MAX_GAP} are bridged){f", {left} more unfitted steps later" if left else ""}')
        steps[k:end + 1] = np.mean([steps[j] for j in (k - 1, end + 1) if 0 <= j < n], axis=0)
        k = end + 1
    return None


def label_ego_poses(label_file, calib, num_frames=None):
    """Planar LiDAR poses of every frame of a label file, from its static objects.

    Args:
        label_file: ``label_02/SSSS.txt``; calib: its :class:`~..kitti.reader.Calibration` or a
            calibration file path; num_frames: frames to pose (default: last labelled + 1).
    Returns:
        :class:`LabelPoses`.
    Raises:
        KittiFormatError naming the file and frame: a track labelled twice in one frame, labels
        beyond ``num_frames``.
    """
    if not hasattr(calib, 'tr_velo_to_cam'):
        calib = read_calib(calib)
    labels = read_tracking_labels(label_file, calib)
    frames = np.array([lb.frame for lb in labels], np.int64)
    tracks = np.array([lb.track_id for lb in labels], np.int64)
    boxes = np.array([lb.box_lidar for lb in labels], np.float64).reshape(-1, 7)
    if num_frames is None:
        from .replay import label_frames  # here: the replay imports this module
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
    usable = np.ones(frames.size, bool)
    steps, counts, static, problem = _fit_all(by_frame, boxes[:, :2], boxes[:, 6], usable)
    for _ in range(SCREEN_PASSES):  # drop what moves in the world of the last fit, refit
        if problem is not None:
            break
        moving = _moving(frames, tracks, boxes[:, :2], _chain(steps))
        if not (usable & moving).any():
            break
        usable &= ~moving
        steps, counts, static, problem = _fit_all(by_frame, boxes[:, :2], boxes[:, 6], usable)
    if problem is not None:
        return LabelPoses(None, counts, static, f'{label_file}: {problem}')
    return LabelPoses(_chain(steps), counts, static)
