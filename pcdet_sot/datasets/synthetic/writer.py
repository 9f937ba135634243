"""Write simulated sequences in the KITTI tracking layout::

    OUT/training/velodyne/SSSS/FFFFFF.bin   float32 (N, 4): x, y, z, intensity in [0, 1]
    OUT/training/label_02/SSSS.txt          one line per labelled object and frame
    OUT/training/calib/SSSS.txt             P0-P3, R_rect, Tr_velo_cam, Tr_imu_velo
    OUT/training/synthetic/SSSS.json        the stamp: generator version, seed, frames, sensor
"""

import numpy as np

from .calib import format_calibration, make_calibration
from .labels import label_lines
from .scene import Scene
from .stamp import sequence_paths, write_stamp


def sequence_inputs(seed, seq, num_frames, lidar):
    """The scene, calibration and sensor-noise generator of sequence ``seq``; they depend
    only on ``(seed, seq, num_frames)`` and the sensor's spec."""
    scene_seed, calib_seed, noise_seed = np.random.SeedSequence([seed, seq]).spawn(3)
    scene = Scene(scene_seed, num_frames, mount_height=lidar.spec.mount_height,
                  max_range=lidar.spec.max_range)
    return scene, make_calibration(np.random.default_rng(calib_seed)), np.random.default_rng(noise_seed)


def write_sequence(root, seq, num_frames, seed, lidar, on_frame=None):
    """Simulate and write sequence ``seq``; its stamp is written last.

    Args:
        seed: the dataset seed. lidar: a :class:`~.sensor.Lidar`.
        on_frame: called after each frame is written.
    Returns:
        ``{'tracks': {track_id: {'name', 'frames', 'frames_with_points'}}, 'points': [...]}``:
        per track its labelled frames and those where it has points of its own (ground
        excluded), and the point count of every frame.
    """
    scene, calib, noise = sequence_inputs(seed, seq, num_frames, lidar)
    velo_dir, label_file, calib_file = sequence_paths(root, seq)
    velo_dir.mkdir(parents=True, exist_ok=True)
    for stale in velo_dir.glob('*.bin'):  # a longer earlier run must not leave scans behind
        stale.unlink()
    label_file.parent.mkdir(parents=True, exist_ok=True)
    calib_file.parent.mkdir(parents=True, exist_ok=True)
    calib_file.write_text(format_calibration(calib))
    tracks, lines, n_points = {}, [], []
    for k in range(num_frames):
        f = scene.frame(k)
        points, potential, visible, owner = lidar.scan(f.prims, f.owner, f.ground, len(f.names), noise)
        points.tofile(velo_dir / f'{k:06d}.bin')
        n_points.append(points.shape[0])
        lines += label_lines(k, f.boxes, f.names, f.track_ids, potential, visible, calib)
        own = np.bincount(owner[owner >= 0], minlength=len(f.names))
        for i, tid in enumerate(f.track_ids):
            t = tracks.setdefault(int(tid), {'name': f.names[i], 'frames': 0, 'frames_with_points': 0})
            t['frames'] += 1
            t['frames_with_points'] += int(own[i] > 0)
        if on_frame is not None:
            on_frame()
    label_file.write_text(''.join(line + '\n' for line in lines))
    write_stamp(root, seq, seed, num_frames, lidar.spec)
    return {'tracks': tracks, 'points': n_points}
