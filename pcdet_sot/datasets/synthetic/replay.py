"""KITTI replay: the labelled objects of a real KITTI tracking folder, rendered by the built-in
LiDAR.

For every frame ``0 .. last labelled frame`` of a sequence, the objects labelled in that frame
(every class, DontCare skipped) are drawn with the class shapes of :mod:`.shapes` at the
label's size, position and heading, on a ground plane fitted to the boxes' bottoms, among
static scenery (:mod:`.replay_scenery`), and ray-cast by :class:`~.sensor.Lidar`. Everything
but the points is KITTI's: the label file is copied unchanged, so the tracklets, their motion,
lengths and the splits are the real ones.

Ego motion: with ``oxts/SSSS.txt`` in the source folder the sensor's poses come from it
(:mod:`.oxts`) and the scenery stands still in the world; without it the scenery is fixed
relative to the sensor (the caller is told once, never a made-up pose). ``ego_poses='labels'``
estimates them from the label file instead (:mod:`.ego_from_labels`: its static objects), with
the same fallback, logged, when they are too few; ``'none'`` ignores oxts. A choice other than
``'auto'`` is recorded in the stamp (:func:`stale_replay_sequences`).

Output, per sequence, in the KITTI tracking layout::

    OUT/training/velodyne/SSSS/FFFFFF.bin   rendered scans
    OUT/training/label_02/SSSS.txt          the source label file, byte for byte
    OUT/training/calib/SSSS.txt             the calibration used
    OUT/training/oxts/SSSS.txt              the source poses, when there are any
    OUT/training/replay/SSSS.json           the stamp (written last, see :func:`stale_replay_sequences`)
"""
import hashlib
import json
import logging
import shutil
from pathlib import Path

import numpy as np

from ..kitti.reader import KittiFormatError, label_frames, read_calib, read_tracking_labels
from .ego_from_labels import label_ego_poses
from .oxts import lidar_planar_poses, read_imu_to_velo, read_oxts
from .render_randomisation import frame_beam_mask, lidar_spec_for, render_for
from .replay_scenery import replay_scenery
from .scene import FRAME_DT, FrameInput
from .sensor import Lidar, LidarSpec
from .shapes import KITTI_SHAPES, SHAPE_MIN_SIZE, object_template, place_templates
from .stamp import GENERATOR_VERSION, RENDER_KEYS, read_stamp, stamp_contents

logger = logging.getLogger(__name__)
EGO_POSES = ('auto', 'labels', 'none')  # auto: oxts/SSSS.txt when there is one, else none

# Bump whenever a change alters what a (source folder, seed) pair renders to.
REPLAY_VERSION = 1
MOUNT_HEIGHT = 1.73        # KITTI's velodyne above the road
GROUND_FIT_RANGE = 40.0    # boxes nearer than this (m) place the ground plane
MAX_GROUND_SLOPE = 0.08
_STRIDE = {'Pedestrian': 1.4, 'Cyclist': 2.2}  # metres per gait / pedal cycle, as in the synthetic world


def replay_lidar_spec():
    """The sensor of the replay (see docs/benchmarks.md, KITTI replay fidelity)."""
    return LidarSpec()


def fit_ground(boxes, mount_height=MOUNT_HEIGHT):
    """Plane ``z = g0 x + g1 y + g2`` (sensor frame) through the bottoms of ``boxes (K, 7)``
    nearer than ``GROUND_FIT_RANGE``, pulled towards the level road ``z = -mount_height`` as
    much as one box pulls it, slopes clipped to ``MAX_GROUND_SLOPE``."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    near = boxes[np.hypot(boxes[:, 0], boxes[:, 1]) < GROUND_FIT_RANGE]
    a = np.column_stack([near[:, 0], near[:, 1], np.ones(len(near))])
    z = near[:, 2] - near[:, 5] / 2
    prior = np.diag([GROUND_FIT_RANGE / 2, GROUND_FIT_RANGE / 2, 1.0])
    a = np.vstack([a, prior])
    z = np.concatenate([z, [0.0, 0.0, -mount_height]])
    g = np.linalg.lstsq(a, z, rcond=None)[0]
    g[:2] = np.clip(g[:2], -MAX_GROUND_SLOPE, MAX_GROUND_SLOPE)
    return g


def _to_frame(xy_yaw, pose):
    """Scenery-frame ``(N, 2)`` points -> the sensor frame of ``pose = [x, y, z, yaw]``."""
    c, s = np.cos(pose[3]), np.sin(pose[3])
    d = xy_yaw - pose[:2]
    return np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], axis=1)


class ReplaySequence:
    """One sequence of a KITTI tracking folder, ready to render frame by frame.

    Args:
        label_file, calib_file: the sequence's labels and calibration.
        oxts_file: its GPS/IMU poses, or None (scenery fixed relative to the sensor).
        seq: sequence number; seed: dataset seed (scenery, paint, sensor noise).
        ego_poses: one of ``EGO_POSES`` (module docstring); ``pose_source`` says what was used
            (``'oxts' | 'labels' | 'none'``), ``pose_fit`` the :class:`.LabelPoses` when asked.
        scenery_mix: :class:`~.replay_scenery.SceneryMix` (default: the plain replay's street).
    """

    def __init__(self, label_file, calib_file, oxts_file, seq, seed, max_range=80.0, scenery_mix=None,
                 ego_poses='auto'):
        self.label_file, self.seq = Path(label_file), int(seq)
        calib = read_calib(calib_file)
        frames = label_frames(label_file)
        if not frames:
            raise KittiFormatError(f'{label_file}: no label lines, nothing to replay')
        self.num_frames = max(frames) + 1
        labels = read_tracking_labels(label_file, calib)
        unknown = sorted({lb.type for lb in labels} - set(KITTI_SHAPES))
        if unknown:
            raise KittiFormatError(f'{label_file}: label types {unknown} have no shape; known: '
                                   f'{", ".join(KITTI_SHAPES)} (and DontCare)')
        self.frame_of = np.array([lb.frame for lb in labels], dtype=np.int64)
        self.boxes = np.array([lb.box_lidar for lb in labels], dtype=np.float64).reshape(-1, 7)
        self.names = [lb.type for lb in labels]
        self.track_ids = np.array([lb.track_id for lb in labels], dtype=np.int64)
        self.seed, self.max_range = int(seed), max_range
        self.poses, self.pose_source, self.pose_fit = None, 'none', None
        if ego_poses not in EGO_POSES:
            raise ValueError(f'ego_poses {ego_poses!r}: expected one of {", ".join(EGO_POSES)}')
        if ego_poses == 'auto' and oxts_file is not None:
            self.poses = lidar_planar_poses(read_oxts(oxts_file, self.num_frames), read_imu_to_velo(calib_file))
            self.pose_source = 'oxts'
        elif ego_poses == 'labels':
            self.pose_fit = label_ego_poses(label_file, calib, self.num_frames)
            if self.pose_fit.poses is None:
                logger.warning(f'sequence {self.seq:04d}: no ego poses from its labels ({self.pose_fit.reason}); '
                               f'its scenery is fixed relative to the sensor')
            else:
                self.poses, self.pose_source = self.pose_fit.poses, 'labels'
        self.ego_stamp = {} if ego_poses == 'auto' else {'ego_poses': ego_poses, 'ego_poses_used': self.pose_source}
        self._by_frame = [np.flatnonzero(self.frame_of == k) for k in range(self.num_frames)]
        self.ground = np.array([fit_ground(self.boxes[i]) for i in self._by_frame])
        centres = self._scenery_xy(self.boxes[:, :2], self.frame_of)
        self._gait = self._gait_phase(centres)
        sensor = self._scenery_xy(np.zeros((self.num_frames, 2)), np.arange(self.num_frames))
        if self.poses is None:
            ground_z = np.full(self.num_frames, np.median(self.ground[:, 2]))
        else:
            ground_z = self.poses[:, 2] + self.ground[:, 2]
        rng = np.random.default_rng([self.seed, self.seq, 0])
        self.scenery = replay_scenery(sensor, ground_z, sensor[self.frame_of], centres,
                                      np.hypot(self.boxes[:, 3], self.boxes[:, 4]) / 2, rng, mix=scenery_mix)
        self._scenery_r = np.hypot(self.scenery[:, 4], self.scenery[:, 5])
        self._templates = {}

    def _scenery_xy(self, xy, frames):
        """Sensor-frame ``xy (N, 2)`` seen in ``frames (N,)`` -> the scenery frame."""
        if self.poses is None:
            return np.asarray(xy, dtype=np.float64)
        p = self.poses[frames]
        c, s = np.cos(p[:, 3]), np.sin(p[:, 3])
        return np.stack([p[:, 0] + xy[:, 0] * c - xy[:, 1] * s, p[:, 1] + xy[:, 0] * s + xy[:, 1] * c], axis=1)

    def _gait_phase(self, centres):
        """``(L, 2)`` gait ``[phase, scale]`` per label: distance walked along the track over the
        stride, and the stride's scale from the speed (standing pedestrians do not swing)."""
        gait = np.zeros((len(self.names), 2))
        for tid in np.unique(self.track_ids):
            idx = np.flatnonzero(self.track_ids == tid)
            idx = idx[np.argsort(self.frame_of[idx])]
            shape = KITTI_SHAPES[self.names[idx[0]]]
            if shape not in _STRIDE:
                continue
            step = np.linalg.norm(np.diff(centres[idx], axis=0), axis=1)
            dt = np.maximum(np.diff(self.frame_of[idx]), 1) * FRAME_DT
            gait[idx, 0] = 2 * np.pi * np.concatenate([[0.0], np.cumsum(step)]) / _STRIDE[shape]
            speed = np.concatenate([[0.0], step / dt])
            gait[idx, 1] = np.clip(speed, 0, 1) if shape == 'Pedestrian' else 1.0
        return gait

    def _template(self, i):
        """The shape of label ``i``: its paint is drawn per track, so it stays the same in every frame."""
        shape = KITTI_SHAPES[self.names[i]]
        size = np.maximum(self.boxes[i, 3:6], SHAPE_MIN_SIZE[shape])
        key = (int(self.track_ids[i]), shape, *np.round(size, 3))
        if key not in self._templates:
            rng = np.random.default_rng([self.seed, self.seq, 1, int(self.track_ids[i]) + 1])
            self._templates[key] = object_template(shape, size, rng)
        return self._templates[key]

    def frame(self, k):
        """:class:`~.scene.FrameInput` of frame ``k`` (sensor frame); its objects are the
        frame's labels in file order."""
        if not 0 <= k < self.num_frames:
            raise IndexError(f'frame {k} outside 0..{self.num_frames - 1}')
        idx = self._by_frame[k]
        tpls = [self._template(i) for i in idx]
        tpl = np.concatenate(tpls) if tpls else np.zeros((0, 11))
        obj = np.repeat(np.arange(idx.size), [t.shape[0] for t in tpls])
        b = self.boxes[idx]
        poses = np.column_stack([b[:, 0], b[:, 1], b[:, 2] - b[:, 5] / 2, b[:, 6]])
        obj_prims = place_templates(tpl, obj, poses, self._gait[idx])
        static = self.scenery.copy()
        if self.poses is not None:
            pose = self.poses[k]
            static[:, 1:3] = _to_frame(static[:, 1:3], pose)
            static[:, 3] -= pose[3]
            static[:, 6:8] -= pose[2]
        near = np.hypot(static[:, 1], static[:, 2]) - self._scenery_r < self.max_range
        prims = np.concatenate([static[near], obj_prims])
        owner = np.concatenate([np.full(int(near.sum()), -1, np.int64), obj])
        return FrameInput(prims, owner, self.ground[k], b.copy(), [self.names[i] for i in idx],
                          self.track_ids[idx].copy())


def _sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def replay_stamp_path(root, seq):
    return Path(root) / 'training' / 'replay' / f'{seq:04d}.json'


def replay_stamp_contents(seed, num_frames, lidar_spec, label_sha256, render=None, ego=None):
    """What a replayed sequence's stamp holds; the synthetic generator's version is in it too,
    since the replay draws with its shapes and sensor (``render``: see :func:`write_replay_sequence`)."""
    return dict(stamp_contents(seed, num_frames, lidar_spec, render), replay_version=REPLAY_VERSION,
                labels_sha256=label_sha256, **(ego or {}))


def write_replay_sequence(out_root, label_file, calib_file, oxts_file, seq, seed=0, lidar=None, on_frame=None,
                          render=None, ego_poses='auto'):
    """Render and write one sequence (module docstring); the stamp is written last.

    ``render``: a randomised render's :class:`~.render_randomisation.RenderParams` (its noise,
    dropout, dead beams, intensity model and scenery mix replace the plain ones, and the stamp
    records them), or None: the plain render.

    ``ego_poses``: see :class:`ReplaySequence`; other than ``'auto'`` the stamp records it.

    Returns:
        ``{'frames': n, 'points': [per-frame point counts], 'poses': 'oxts' | 'labels' | 'none',
        'seq': seq}``.
    """
    lidar = lidar if lidar is not None else Lidar(replay_lidar_spec(), seed=seed)
    if render is not None:
        lidar = Lidar(lidar_spec_for(render, lidar.spec), seed=seed)
    replay = ReplaySequence(label_file, calib_file, oxts_file, seq, seed, max_range=lidar.spec.max_range,
                            scenery_mix=None if render is None else render.scenery, ego_poses=ego_poses)
    train = Path(out_root) / 'training'
    velo_dir = train / 'velodyne' / f'{seq:04d}'
    velo_dir.mkdir(parents=True, exist_ok=True)
    for stale in velo_dir.glob('*.bin'):
        stale.unlink()
    targets = {'label_02': label_file, 'calib': calib_file, 'oxts': oxts_file}
    for folder, src in targets.items():
        dst = train / folder / f'{seq:04d}.txt'
        if src is None:
            dst.unlink(missing_ok=True)
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        if Path(src).resolve() != dst.resolve():
            shutil.copyfile(src, dst)
    noise = np.random.default_rng([seed, seq, 2])
    counts = []
    for k in range(replay.num_frames):
        f = replay.frame(k)
        mask = None if render is None else frame_beam_mask(render, seed, seq, k, lidar.tan_el.size)
        points = lidar.scan(f.prims, f.owner, f.ground, len(f.names), noise, beam_mask=mask,
                            intensity=None if render is None else render.intensity)[0]
        points.tofile(velo_dir / f'{k:06d}.bin')
        counts.append(points.shape[0])
        if on_frame is not None:
            on_frame()
    stamp = replay_stamp_path(out_root, seq)
    stamp.parent.mkdir(parents=True, exist_ok=True)
    tmp = stamp.with_suffix('.json.tmp')
    tmp.write_text(json.dumps(replay_stamp_contents(seed, replay.num_frames, lidar.spec, _sha256(label_file),
                                                    render, ego=replay.ego_stamp), indent=1))
    tmp.replace(stamp)
    return {'frames': replay.num_frames, 'points': counts, 'poses': replay.pose_source, 'seq': seq}


def replay_stamp_problem(stamp, label_file):
    """What is wrong with a replay stamp for a dataset reading it
    (:data:`pcdet_sot.datasets.data_stamps.STAMP_KINDS`): another replay or generator version, or
    a label file edited since its scans were rendered; None when current (the seed is the user's)."""
    wrong = [f'{key} {stamp.get(key)!r} (current: {want})' for key, want in
             (('replay_version', REPLAY_VERSION), ('generator_version', GENERATOR_VERSION)) if stamp.get(key) != want]
    if Path(label_file).is_file() and stamp.get('labels_sha256') != _sha256(label_file):
        wrong.append(f'{label_file} changed since its scans were rendered')
    return ', '.join(wrong) or None


def stale_replay_sequences(root, sequences, seed=0, lidar_spec=None, randomise=False, ego_poses='auto'):
    """Replayed sequences under ``root`` that the current replay would not make (``randomise``:
    asked for the randomised render, whose drawn parameters must match too; a plain render is
    stale when asked randomised and the other way round).

    ``ego_poses``: the poses asked for (:class:`ReplaySequence`); a sequence rendered with
    another choice is stale (its stamp's ``ego_poses``, absent for ``'auto'``).

    Returns:
        ``{seq: reason}`` (``'absent'`` when the sequence has no label file at all).
    """
    spec = lidar_spec if lidar_spec is not None else replay_lidar_spec()
    stale = {}
    for seq in sequences:
        path = replay_stamp_path(root, seq)
        label_file = Path(root) / 'training' / 'label_02' / f'{seq:04d}.txt'
        if not path.is_file():
            stale[seq] = 'absent' if not label_file.exists() else (
                f'{label_file} has no replay stamp {path} (an older replay, or its writing was interrupted)')
            continue
        have = read_stamp(path)
        if have.get('ego_poses', 'auto') != ego_poses:
            stale[seq] = f'{path}: rendered with ego_poses {have.get("ego_poses", "auto")!r}, asked {ego_poses!r}'
            continue
        render = render_for(seed, seq, randomise, spec.elevations_deg.size)
        want = replay_stamp_contents(seed, have.get('num_frames'), spec if render is None else
                                     lidar_spec_for(render, spec), _sha256(label_file), render)
        diff = [k for k in (*want, *(k for k in RENDER_KEYS if k not in want)) if have.get(k) != want.get(k)]
        if diff:
            stale[seq] = f'{path}: {", ".join(diff)} differ from the current replay'
    return stale
