"""Readers for the KITTI tracking layout: ``velodyne/SSSS/FFFFFF.bin``, ``label_02/SSSS.txt``,
``calib/SSSS.txt``. Every malformed input raises :class:`KittiFormatError` naming the file
(and the line or key): a wrong column count, a non-numeric, NaN or inf value, a non-positive
box size (DontCare lines keep KITTI's -1 / -10 / -1000 placeholders), bytes that are not UTF-8."""
import os
from dataclasses import dataclass

import numpy as np

from pcdet_sot.utils.box_utils import boxes_camera_to_lidar

LABEL_COLUMNS = 17
POINT_BYTES = 16  # x, y, z, reflectance as float32

# calib key -> accepted spellings (tracking files have no colon, object files have one)
CALIB_KEYS = {
    'r_rect': ('R_rect', 'R0_rect'),
    'tr_velo_to_cam': ('Tr_velo_cam', 'Tr_velo_to_cam'),
    'p2': ('P2',),
}
CALIB_SHAPES = {'r_rect': (3, 3), 'tr_velo_to_cam': (3, 4), 'p2': (3, 4)}


class KittiFormatError(ValueError):
    """A KITTI file that does not have the expected layout."""


def read_velodyne(path):
    """``(N, 4)`` float32 points ``[x, y, z, reflectance]`` of one ``.bin`` scan."""
    path = os.fspath(path)
    size = os.path.getsize(path)
    if size % POINT_BYTES:
        raise KittiFormatError(f"{path}: {size} bytes is not a multiple of {POINT_BYTES} "
                               f"(4 float32 per point); the scan is truncated or not a KITTI .bin")
    points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    if not np.isfinite(points).all():
        bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
        raise KittiFormatError(f"{path}: {bad.size} points hold NaN or inf values "
                               f"(first at point index {bad[0]})")
    return points


@dataclass(frozen=True)
class Calibration:
    """``r_rect`` (3, 3) rectification, ``tr_velo_to_cam`` (3, 4) velodyne -> reference camera,
    ``p2`` (3, 4) projection of the left colour camera."""
    r_rect: np.ndarray
    tr_velo_to_cam: np.ndarray
    p2: np.ndarray

    def boxes_camera_to_lidar(self, boxes_cam):
        """``(N, 7)`` ``[x, y, z, h, w, l, ry]`` camera boxes -> ``(N, 7)`` LiDAR boxes."""
        return boxes_camera_to_lidar(boxes_cam, self.r_rect, self.tr_velo_to_cam)


def text_lines(path):
    """``(line number, text)`` of each non-blank line of a text file; bytes that are not UTF-8
    raise :class:`KittiFormatError` naming the line (KITTI's text files are plain ASCII)."""
    with open(path, 'rb') as f:
        data = f.read()
    for line_no, raw in enumerate(data.splitlines(), 1):
        try:
            text = raw.decode('utf-8')
        except UnicodeDecodeError as err:
            raise KittiFormatError(f"{path}, line {line_no}: byte {raw[err.start]:#04x} at column {err.start + 1} "
                                   f"is not UTF-8 text (a KITTI text file is plain ASCII)") from None
        if text.strip():
            yield line_no, text


def _check_finite(path, line_no, what, values):
    values = np.asarray(values, dtype=np.float64)
    if not np.isfinite(values).all():
        raise KittiFormatError(f"{path}, line {line_no}: {what} holds NaN or inf ({values.tolist()})")


def read_calib(path):
    """Parse a KITTI calibration file in either key style into a :class:`Calibration`."""
    path = os.fspath(path)
    entries = {}
    for line_no, line in text_lines(path):
        parts = line.split()
        key = parts[0].rstrip(':')
        try:
            entries[key] = (line_no, np.array([float(v) for v in parts[1:]], dtype=np.float64))
        except ValueError as err:
            raise KittiFormatError(f"{path}, line {line_no}: key '{key}' has a non-numeric "
                                   f"value ({err})") from None
    values = {}
    for name, spellings in CALIB_KEYS.items():
        found = [s for s in spellings if s in entries]
        if not found:
            raise KittiFormatError(f"{path}: missing calibration key {' / '.join(spellings)} "
                                   f"(keys present: {', '.join(entries) or 'none'})")
        line_no, vals = entries[found[0]]
        shape = CALIB_SHAPES[name]
        if vals.size != shape[0] * shape[1]:
            raise KittiFormatError(f"{path}, line {line_no}: key '{found[0]}' has {vals.size} "
                                   f"values, expected {shape[0] * shape[1]}")
        _check_finite(path, line_no, f"key '{found[0]}'", vals)
        values[name] = vals.reshape(shape)
    return Calibration(**values)


@dataclass(frozen=True)
class TrackingLabel:
    """One object of one frame in ``label_02/SSSS.txt``.

    ``bbox`` (4,) 2D box in the image; ``box_camera`` (7,) ``[x, y, z, h, w, l, ry]`` in
    rectified camera coordinates (bottom centre); ``box_lidar`` (7,)
    ``[x, y, z, dx, dy, dz, heading]`` in the LiDAR frame (centre).
    """
    frame: int
    track_id: int
    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox: np.ndarray
    box_camera: np.ndarray
    box_lidar: np.ndarray


def _parse_label_line(path, line_no, parts):
    if len(parts) != LABEL_COLUMNS:
        raise KittiFormatError(f"{path}, line {line_no}: {len(parts)} columns, expected "
                               f"{LABEL_COLUMNS} (frame, track_id, type, truncated, occluded, "
                               f"alpha, bbox x4, h, w, l, x, y, z, rotation_y)")
    try:
        frame, track_id, occluded = int(parts[0]), int(parts[1]), int(parts[4])
        numbers = [float(v) for v in parts[3:4] + parts[5:]]
    except ValueError as err:
        raise KittiFormatError(f"{path}, line {line_no}: non-numeric value ({err})") from None
    _check_finite(path, line_no, 'the label', numbers)
    h_w_l = numbers[6:9]
    if parts[2] != 'DontCare' and min(h_w_l) <= 0:
        raise KittiFormatError(f"{path}, line {line_no}: {parts[2]} box size h, w, l = {h_w_l} is not positive")
    return frame, track_id, parts[2], occluded, numbers


def label_frames(label_file):
    """Frame numbers of every line of a label file (DontCare included)."""
    frames = []
    with open(label_file, encoding='utf-8') as f:
        for line_no, line in enumerate(f, 1):
            parts = line.split()
            if parts:
                if not parts[0].lstrip('-').isdigit():
                    raise KittiFormatError(f'{label_file}, line {line_no}: frame {parts[0]!r} is not an integer')
                frames.append(int(parts[0]))
    return frames


def read_tracking_labels(path, calib):
    """All non-DontCare objects of a tracking label file, in file order, as
    :class:`TrackingLabel` records (LiDAR boxes via ``calib``)."""
    path = os.fspath(path)
    rows = []
    for line_no, line in text_lines(path):
        row = _parse_label_line(path, line_no, line.split())
        if row[2] != 'DontCare':
            rows.append(row)
    if not rows:
        return []
    numbers = np.array([r[4] for r in rows], dtype=np.float64)  # truncated, alpha, bbox4, hwl, xyz, ry
    h_w_l, xyz, ry = numbers[:, 6:9], numbers[:, 9:12], numbers[:, 12:13]
    boxes_camera = np.concatenate([xyz, h_w_l, ry], axis=1)
    boxes_lidar = calib.boxes_camera_to_lidar(boxes_camera)
    return [TrackingLabel(frame=r[0], track_id=r[1], type=r[2], truncated=float(n[0]),
                          occluded=r[3], alpha=float(n[1]), bbox=n[2:6].copy(),
                          box_camera=bc, box_lidar=bl)
            for r, n, bc, bl in zip(rows, numbers, boxes_camera, boxes_lidar)]
