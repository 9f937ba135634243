"""A KITTI-like calibration per sequence: four camera projections, rectification, velodyne ->
camera and IMU -> velodyne, written with the KITTI *tracking* keys (``P0:`` .. ``P3:``,
``R_rect``, ``Tr_velo_cam``, ``Tr_imu_velo``).

The values are our own: a ~720 px pinhole, small random rotations around the nominal axis
swap (LiDAR x forward, y left, z up -> camera x right, y down, z forward) and offsets of the
size of a car roof rig.
"""
from dataclasses import dataclass

import numpy as np

IMAGE_SIZE = (1242, 375)  # width, height of the colour camera image
# LiDAR axes -> camera axes: x_cam = -y_lidar, y_cam = -z_lidar, z_cam = x_lidar
AXIS_SWAP = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def small_rotation(rng, max_deg):
    """Rotation about a random axis by up to ``max_deg`` degrees (Rodrigues)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0, max_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@dataclass
class SyntheticCalibration:
    """``p`` (4, 3, 4) projections P0-P3, ``r_rect`` (3, 3), ``tr_velo_to_cam`` (3, 4),
    ``tr_imu_to_velo`` (3, 4)."""
    p: np.ndarray
    r_rect: np.ndarray
    tr_velo_to_cam: np.ndarray
    tr_imu_to_velo: np.ndarray

    @property
    def p2(self):
        return self.p[2]

    def lidar_to_rect(self, xyz):
        """``(N, 3)`` LiDAR points -> rectified camera frame."""
        ref = xyz @ self.tr_velo_to_cam[:, :3].T + self.tr_velo_to_cam[:, 3]
        return ref @ self.r_rect.T

    def rect_to_image(self, xyz_rect):
        """``(N, 3)`` rectified points -> ``(N, 2)`` P2 pixels and ``(N,)`` depth."""
        hom = np.concatenate([xyz_rect, np.ones((xyz_rect.shape[0], 1))], axis=1) @ self.p2.T
        depth = hom[:, 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            return hom[:, :2] / depth[:, None], depth


def make_calibration(rng):
    """A random calibration near the KITTI rig's values."""
    f = rng.uniform(700.0, 725.0)
    cx, cy = rng.uniform(600.0, 612.0), rng.uniform(170.0, 185.0)
    base_x = {0: 0.0, 1: -0.537, 2: 0.06, 3: -0.473}  # camera offsets along the rig (m)
    p = np.zeros((4, 3, 4))
    for cam, bx in base_x.items():
        p[cam, :, :3] = [[f, 0, cx], [0, f, cy], [0, 0, 1]]
        if cam >= 2:  # colour cameras sit slightly off the greyscale ones' plane
            off = np.array([bx, rng.normal(0, 3e-4), rng.uniform(2.5e-3, 3e-3)])
            p[cam, :, 3] = p[cam, :, :3] @ off
        else:
            p[cam, 0, 3] = f * bx
    r_rect = small_rotation(rng, 0.8)
    tr = np.zeros((3, 4))
    tr[:, :3] = small_rotation(rng, 1.0) @ AXIS_SWAP
    tr[:, 3] = np.array([-0.004, -0.076, -0.272]) + rng.normal(0, 0.01, 3)
    imu = np.zeros((3, 4))
    imu[:, :3] = small_rotation(rng, 1.0)
    imu[:, 3] = np.array([-0.81, 0.32, -0.80]) + rng.normal(0, 0.01, 3)
    # round to the written precision so labels agree exactly with what a reader parses
    return SyntheticCalibration(*(_as_written(a) for a in (p, r_rect, tr, imu)))


def _as_written(a):
    return np.array([float(_fmt(v)) for v in a.reshape(-1)]).reshape(a.shape)


def _fmt(values):
    return ' '.join(f'{v:.12e}' for v in np.asarray(values).reshape(-1))


def format_calibration(calib):
    """The text of a KITTI tracking ``calib/SSSS.txt``."""
    lines = [f'P{i}: {_fmt(calib.p[i])}' for i in range(4)]
    lines += [f'R_rect {_fmt(calib.r_rect)}', f'Tr_velo_cam {_fmt(calib.tr_velo_to_cam)}',
              f'Tr_imu_velo {_fmt(calib.tr_imu_to_velo)}']
    return '\n'.join(lines) + '\n'
