"""Built-in synthetic LiDAR world written in the KITTI tracking layout.

``generate_dataset(out_dir, num_sequences, num_frames, seed)`` simulates street scenes (a
moving ego car with a 64-beam spinning LiDAR, traffic, pedestrians, cyclists, parked cars,
buildings and street furniture) and writes them as ``training/velodyne``, ``label_02`` and
``calib`` exactly like KITTI tracking, so the KITTI reader and everything after it run on it
unchanged. The default 21 sequences let the standard splits (train 0-16, val 17-18, test
19-20) apply.
"""
import numbers
from pathlib import Path

import numpy as np

from .sensor import Lidar, LidarSpec
from .stamp import GENERATOR_VERSION, sequence_paths, stale_sequences, stamp_path
from .writer import sequence_inputs, write_sequence

__all__ = ['generate_dataset', 'generate_sequences', 'stale_sequences', 'stamp_path', 'GENERATOR_VERSION',
           'sequence_inputs', 'Lidar', 'LidarSpec']


def _check_int(name, value, lo, hi):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise ValueError(f'{name} must be an integer in [{lo}, {hi}], got {value!r}')
    return int(value)


def generate_dataset(out_dir, num_sequences=21, num_frames=100, seed=0, lidar_spec=None,
                     overwrite=False, progress=False):
    """Simulate sequences ``0 .. num_sequences - 1`` into ``out_dir``; see :func:`generate_sequences`."""
    num_sequences = _check_int('num_sequences', num_sequences, 1, 10000)
    return generate_sequences(out_dir, range(num_sequences), num_frames, seed, lidar_spec, overwrite, progress)


def generate_sequences(out_dir, sequences, num_frames=100, seed=0, lidar_spec=None, overwrite=False,
                       progress=False):
    """Simulate the sequences numbered ``sequences``, ``num_frames`` frames (10 Hz) each, into
    ``out_dir``, each with its stamp (:mod:`.stamp`).

    Sequence ``s`` depends only on ``(seed, s, num_frames, lidar_spec)``, so a dataset can be
    made piecewise (e.g. the test split first, the train split when it is needed).

    Args:
        out_dir: dataset root; files go to ``out_dir/training/...``.
        lidar_spec: a :class:`LidarSpec` (default: HDL-64E-like).
        overwrite: replace sequences already written there (otherwise that is an error).
        progress: show a tqdm bar over all frames.
    Returns:
        ``{'sequences': n, 'frames': n, 'points_per_frame': mean, 'classes': {name:
        {'tracklets', 'frames', 'tracklets_with_points', 'frames_with_points'}}}``.
    """
    sequences = [_check_int('sequence number', s, 0, 9999) for s in sequences]
    if not sequences or len(set(sequences)) != len(sequences):
        raise ValueError(f'sequences must be distinct and at least one, got {sequences}')
    num_frames = _check_int('num_frames', num_frames, 1, 999999)
    seed = _check_int('seed', seed, 0, 2 ** 63 - 1)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f'out_dir {out_dir} exists and is not a directory')
    if not overwrite:
        for seq in sequences:
            label_file = sequence_paths(out_dir, seq)[1]
            if label_file.exists():
                raise FileExistsError(f'{label_file} already exists; pass overwrite=True to replace it')
    lidar = Lidar(lidar_spec, seed=seed)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(sequences) * num_frames, unit='frame', desc='synthetic KITTI')
    classes, points = {}, []
    try:
        for seq in sequences:
            stats = write_sequence(out_dir, seq, num_frames, seed, lidar,
                                   on_frame=bar.update if bar is not None else None)
            points += stats['points']
            for t in stats['tracks'].values():
                c = classes.setdefault(t['name'], dict.fromkeys(
                    ('tracklets', 'frames', 'tracklets_with_points', 'frames_with_points'), 0))
                c['tracklets'] += 1
                c['frames'] += t['frames']
                c['tracklets_with_points'] += int(t['frames_with_points'] > 0)
                c['frames_with_points'] += t['frames_with_points']
    finally:
        if bar is not None:
            bar.close()
    return {'sequences': len(sequences), 'frames': len(points),
            'points_per_frame': float(np.mean(points)), 'classes': classes}
