"""nuScenes records -> the LiDAR conventions of ``pcdet_sot``.

A devkit ``Box`` has ``center (3,)``, ``wlh (3,)`` (width, length, height) and an
``orientation`` quaternion whose x axis runs along the length. A LiDAR box is
``[x, y, z, dx, dy, dz, heading]`` with ``dx`` along the heading, so ``dx = l``, ``dy = w``,
``dz = h`` and the heading is the direction of the length axis projected on the xy plane of
the frame the box is expressed in (the devkit's ``quaternion_yaw``; pyquaternion's
``yaw_pitch_roll`` is not that angle once the box is pitched or rolled in the frame, as boxes
moved into a tilted sensor frame are).
"""
import os

import numpy as np

from pcdet_sot.datasets.nuscenes.devkit import require_devkit

PCD_BIN_FIELDS = 5  # x, y, z, intensity, ring index (float32 each)


def box_to_lidar(box):
    """A devkit ``Box`` -> ``(7,)`` float64 LiDAR box."""
    w, l, h = (float(v) for v in box.wlh)
    yaw = require_devkit().quaternion_yaw(box.orientation)
    return np.array([*np.asarray(box.center, dtype=np.float64), l, w, h, yaw], dtype=np.float64)


def boxes_to_lidar(boxes):
    """A list of devkit ``Box`` -> ``(K, 7)`` float64."""
    if not boxes:
        return np.zeros((0, 7), dtype=np.float64)
    return np.stack([box_to_lidar(b) for b in boxes])


def sensor_to_global(cs_record, pose_record):
    """``(4, 4)`` matrix moving sensor-frame points to the global frame (sensor -> ego via the
    calibrated sensor, ego -> global via the ego pose), the inverse of what
    ``NuScenes.get_sample_data`` applies to boxes."""
    dk = require_devkit()
    ego_from_sensor = dk.transform_matrix(cs_record['translation'], dk.Quaternion(cs_record['rotation']))
    global_from_ego = dk.transform_matrix(pose_record['translation'], dk.Quaternion(pose_record['rotation']))
    return global_from_ego @ ego_from_sensor


def read_lidar_top(path):
    """``(N, 4)`` float32 ``x, y, z, intensity`` of a ``.pcd.bin`` (float32 x 5 per point,
    the ring index dropped), read by the devkit's ``LidarPointCloud``. Raises on a missing
    file, a size that is not a whole number of points, or non-finite values."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"nuScenes LiDAR file missing: {path}")
    size = os.path.getsize(path)
    point_bytes = PCD_BIN_FIELDS * 4
    if size % point_bytes:
        raise ValueError(f"corrupt nuScenes LiDAR file {path}: {size} bytes is not a multiple of "
                         f"{point_bytes} (float32 x, y, z, intensity, ring per point)")
    points = np.ascontiguousarray(require_devkit().LidarPointCloud.from_file(path).points.T,
                                  dtype=np.float32)
    if not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        raise ValueError(f"nuScenes LiDAR file {path} holds non-finite values (first at point {bad})")
    return points


def transform_points(points, matrix):
    """``(N, C>=3)`` points with xyz moved by a ``(4, 4)`` matrix (in float64, returned in the
    input dtype); the other columns kept."""
    out = np.array(points, copy=True)
    xyz = points[:, :3].astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    out[:, :3] = xyz.astype(out.dtype)
    return out
