"""Bird's-eye-view pictures of a tracked object: points, ground truth and predictions.

Each panel is one frame in the LiDAR frame, x and y in metres, with the sensor at the origin
(a marker, or one on the panel's edge pointing to it when it lies outside) and each tracker's 3D
IoU with the ground truth of that frame in the legend.

Needs matplotlib (``pip install -e ".[viz]"``); imported only by the code that draws.
"""
import numpy as np

from ..utils.box_utils import boxes_to_corners_3d
from ..utils.iou3d import boxes_iou3d

GT_STYLE = dict(color='tab:green', lw=2.0, ls='-')
PRED_STYLES = [dict(color='tab:red', lw=1.6, ls='-'), dict(color='tab:blue', lw=1.2, ls='--'),
               dict(color='tab:orange', lw=1.2, ls=':'), dict(color='tab:purple', lw=1.2, ls='-.')]


def _box_outline(ax, box, label=None, **style):
    corners = boxes_to_corners_3d(np.asarray(box, dtype=np.float64).reshape(1, 7))[0, :4, :2]
    loop = np.vstack([corners, corners[:1]])
    ax.plot(loop[:, 0], loop[:, 1], label=label, **style)
    # heading tick: centre -> front edge
    front = corners[[0, 1]].mean(axis=0)
    ax.plot([box[0], front[0]], [box[1], front[1]], color=style.get('color'), lw=style.get('lw', 1.0))


def _sensor_marker(ax, cx, cy, half):
    """The sensor at the LiDAR origin, or on the panel's edge in its direction when off the panel."""
    if max(abs(cx), abs(cy)) <= half:
        ax.plot(0.0, 0.0, marker='^', color='k', ms=6, ls='none', label='sensor (origin)')
        return
    away = -np.array([cx, cy])
    edge = np.array([cx, cy]) + away * (0.94 * half / np.abs(away).max())
    angle = np.degrees(np.arctan2(away[1], away[0])) - 90.0   # the marker's tip points at the sensor
    ax.plot(*edge, marker=(3, 0, angle), color='k', ms=7, ls='none',
            label=f'sensor (origin): {np.hypot(cx, cy):.0f} m this way')


def panel_window(boxes, min_half):
    """``(cx, cy, half)`` of the square panel that holds every box of ``boxes`` (K, 7) whole,
    with at least ``min_half`` metres around the first one's centre."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    corners = boxes_to_corners_3d(boxes)[:, :4, :2].reshape(-1, 2)
    lo = np.minimum(corners.min(axis=0), boxes[0, :2] - min_half)
    hi = np.maximum(corners.max(axis=0), boxes[0, :2] + min_half)
    cx, cy = (lo + hi) / 2
    return float(cx), float(cy), float((hi - lo).max()) / 2 + 0.5


def plot_tracklet_bev(out_path, scans, gt_boxes, predictions, frame_positions, title='', half_extent=None,
                      keep_in_view=None):
    """Save one figure with a panel per frame position.

    Args:
        out_path: PNG file to write.
        scans: list of ``(N, C)`` point arrays, one per tracklet frame.
        gt_boxes: ``(T, 7)`` ground-truth boxes.
        predictions: ``{name: (T, 7) boxes}`` (e.g. the network and the baselines).
        frame_positions: which tracklet frames get a panel.
        half_extent: smallest half size (m) of a panel around the truth (default: 2.5 x the
            box's larger side, at least 3 m).
        keep_in_view: names of ``predictions`` that every panel shows whole together with the
            truth (default: the first one, the model); the others are drawn where they fall in
            the panel, and the legend gives the distance of those outside it.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 7)
    predictions = {name: np.asarray(b, dtype=np.float64).reshape(-1, 7) for name, b in predictions.items()}
    keep = list(predictions)[:1] if keep_in_view is None else list(keep_in_view)
    unknown = [name for name in keep if name not in predictions]
    if unknown:
        raise KeyError(f'keep_in_view names {unknown} are not predictions ({", ".join(predictions)})')
    min_half = max(3.0, 2.5 * float(gt_boxes[0, 3:5].max())) if half_extent is None else half_extent
    fig, axes = plt.subplots(1, len(frame_positions), figsize=(4.2 * len(frame_positions), 4.4), squeeze=False)
    for ax, pos in zip(axes[0], frame_positions):
        cx, cy, half = panel_window(np.vstack([gt_boxes[pos]] + [predictions[n][pos] for n in keep]), min_half)
        pts = np.asarray(scans[pos])
        near = (np.abs(pts[:, 0] - cx) < half) & (np.abs(pts[:, 1] - cy) < half)
        # returns below the box bottom + 0.2 m are drawn faint (ground)
        low = pts[:, 2] < gt_boxes[pos, 2] - gt_boxes[pos, 5] / 2 + 0.2
        ax.scatter(pts[near & low, 0], pts[near & low, 1], s=0.5, c='0.85', linewidths=0)
        ax.scatter(pts[near & ~low, 0], pts[near & ~low, 1], s=1.5, c='0.15', linewidths=0)
        ax.plot(gt_boxes[:pos + 1, 0], gt_boxes[:pos + 1, 1], color=GT_STYLE['color'], lw=0.8, alpha=0.6)
        _box_outline(ax, gt_boxes[pos], label='ground truth', **GT_STYLE)
        for (name, boxes), style in zip(predictions.items(), PRED_STYLES):
            ax.plot(boxes[:pos + 1, 0], boxes[:pos + 1, 1], color=style['color'], lw=0.8, alpha=0.6)
            outside = max(abs(boxes[pos, 0] - cx), abs(boxes[pos, 1] - cy)) > half
            iou = float(boxes_iou3d(boxes[pos:pos + 1], gt_boxes[pos:pos + 1])[0])
            off = np.hypot(*(boxes[pos, :2] - gt_boxes[pos, :2]))
            label = f'{name} (IoU {iou:.2f})' if not outside else \
                f'{name} (IoU {iou:.2f}, off panel, {off:.1f} m from the truth)'
            _box_outline(ax, boxes[pos], label=label, **style)
        _sensor_marker(ax, cx, cy, half)
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_aspect('equal')
        ax.set_xlabel('x (m, LiDAR frame)', fontsize=7)
        ax.set_ylabel('y (m)', fontsize=7)
        ax.set_title(f'frame {pos}', fontsize=9)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc='upper left')
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path
