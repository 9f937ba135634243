"""Bird's-eye-view pictures of a tracked object: points, ground truth and predictions.

Needs matplotlib (``pip install -e ".[viz]"``); imported only by the code that draws.
"""
import numpy as np

from ..utils.box_utils import boxes_to_corners_3d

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


def plot_tracklet_bev(out_path, scans, gt_boxes, predictions, frame_positions, title='', half_extent=None):
    """Save one figure with a panel per frame position.

    Args:
        out_path: PNG file to write.
        scans: list of ``(N, C)`` point arrays, one per tracklet frame.
        gt_boxes: ``(T, 7)`` ground-truth boxes.
        predictions: ``{name: (T, 7) boxes}`` (e.g. the network and the baselines).
        frame_positions: which tracklet frames get a panel.
        half_extent: half size (m) of each panel around the ground truth (default: 2.5 x the
            box's larger side, at least 3 m).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 7)
    if half_extent is None:
        half_extent = max(3.0, 2.5 * float(gt_boxes[0, 3:5].max()))
    fig, axes = plt.subplots(1, len(frame_positions), figsize=(4.2 * len(frame_positions), 4.4), squeeze=False)
    for ax, pos in zip(axes[0], frame_positions):
        cx, cy = gt_boxes[pos, :2]
        pts = np.asarray(scans[pos])
        near = (np.abs(pts[:, 0] - cx) < half_extent) & (np.abs(pts[:, 1] - cy) < half_extent)
        ax.scatter(pts[near, 0], pts[near, 1], s=1.5, c=pts[near, 2], cmap='viridis', linewidths=0)
        ax.plot(gt_boxes[:pos + 1, 0], gt_boxes[:pos + 1, 1], color=GT_STYLE['color'], lw=0.8, alpha=0.6)
        _box_outline(ax, gt_boxes[pos], label='ground truth', **GT_STYLE)
        for (name, boxes), style in zip(predictions.items(), PRED_STYLES):
            boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
            ax.plot(boxes[:pos + 1, 0], boxes[:pos + 1, 1], color=style['color'], lw=0.8, alpha=0.6)
            _box_outline(ax, boxes[pos], label=name, **style)
        ax.set_xlim(cx - half_extent, cx + half_extent)
        ax.set_ylim(cy - half_extent, cy + half_extent)
        ax.set_aspect('equal')
        ax.set_title(f'frame {pos}', fontsize=9)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=7, loc='upper left')
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path
