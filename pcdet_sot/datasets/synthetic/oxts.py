"""Ego poses from KITTI's GPS/IMU files (``oxts/SSSS.txt``, one line per frame).

Each line holds 30 numbers; the first six are latitude, longitude (degrees), altitude (m),
roll, pitch, yaw (rad). As in the KITTI devkit, the position is projected with a Mercator
scale fixed by the first frame's latitude, the orientation is ``Rz(yaw) Ry(pitch) Rx(roll)``,
and every pose is expressed relative to the first frame's IMU. The LiDAR pose follows from the
calibration's ``Tr_imu_velo`` (IMU -> velodyne).

The ray-caster draws vertical prisms under a level sensor, so the replay uses the planar part
of each LiDAR pose: ``[x, y, z, yaw]`` in the first frame's IMU frame (roll and pitch, a few
degrees at most on KITTI's streets, are dropped).
"""
import os

import numpy as np

from ..kitti.reader import KittiFormatError

EARTH_RADIUS = 6378137.0
OXTS_MIN_COLUMNS = 6
IMU_TO_VELO_KEYS = ('Tr_imu_velo', 'Tr_imu_to_velo')


def read_oxts(path, num_frames):
    """``(num_frames, 6)`` ``[lat, lon, alt, roll, pitch, yaw]`` of the first ``num_frames``
    lines of an oxts file; fewer lines, short or non-numeric lines are errors naming the file."""
    path = os.fspath(path)
    rows = []
    with open(path) as f:
        for line_no, line in enumerate(f, 1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) < OXTS_MIN_COLUMNS:
                raise KittiFormatError(f'{path}, line {line_no}: {len(parts)} values, expected at least '
                                       f'{OXTS_MIN_COLUMNS} (lat lon alt roll pitch yaw ...)')
            try:
                row = [float(v) for v in parts[:OXTS_MIN_COLUMNS]]
            except ValueError as err:
                raise KittiFormatError(f'{path}, line {line_no}: non-numeric value ({err})') from None
            if not np.isfinite(row).all():
                raise KittiFormatError(f'{path}, line {line_no}: NaN or inf in {row}')
            rows.append(row)
    if len(rows) < num_frames:
        raise KittiFormatError(f'{path}: {len(rows)} poses for {num_frames} frames (one line per frame)')
    return np.array(rows[:num_frames], dtype=np.float64)


def read_imu_to_velo(calib_path):
    """``(4, 4)`` IMU -> velodyne transform from a calibration file (``Tr_imu_velo`` or
    ``Tr_imu_to_velo``)."""
    calib_path = os.fspath(calib_path)
    with open(calib_path) as f:
        for line_no, line in enumerate(f, 1):
            parts = line.split()
            if parts and parts[0].rstrip(':') in IMU_TO_VELO_KEYS:
                try:
                    vals = np.array([float(v) for v in parts[1:]], dtype=np.float64)
                except ValueError as err:
                    raise KittiFormatError(f'{calib_path}, line {line_no}: non-numeric value ({err})') from None
                if vals.size != 12 or not np.isfinite(vals).all():
                    raise KittiFormatError(f'{calib_path}, line {line_no}: {parts[0]} needs 12 finite values, '
                                           f'got {vals.size}')
                return np.vstack([vals.reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
    raise KittiFormatError(f'{calib_path}: missing calibration key {" / ".join(IMU_TO_VELO_KEYS)} '
                           f'(needed with oxts poses)')


def _rotation(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def imu_poses(oxts):
    """``(F, 4, 4)`` IMU poses relative to the first frame's IMU."""
    oxts = np.asarray(oxts, dtype=np.float64).reshape(-1, OXTS_MIN_COLUMNS)
    scale = np.cos(np.radians(oxts[0, 0]))
    poses = np.zeros((oxts.shape[0], 4, 4))
    for k, (lat, lon, alt, roll, pitch, yaw) in enumerate(oxts):
        poses[k, :3, :3] = _rotation(roll, pitch, yaw)
        poses[k, :3, 3] = [scale * EARTH_RADIUS * np.radians(lon),
                           scale * EARTH_RADIUS * np.log(np.tan(np.pi / 4 + np.radians(lat) / 2)), alt]
        poses[k, 3, 3] = 1.0
    return np.linalg.inv(poses[0]) @ poses


def lidar_planar_poses(oxts, imu_to_velo):
    """``(F, 4)`` LiDAR poses ``[x, y, z, yaw]`` in the first frame's IMU frame."""
    velo = imu_poses(oxts) @ np.linalg.inv(imu_to_velo)
    yaw = np.arctan2(velo[:, 1, 0], velo[:, 0, 0])
    return np.concatenate([velo[:, :3, 3], yaw[:, None]], axis=1)
