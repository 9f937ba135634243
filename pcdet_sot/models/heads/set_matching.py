"""Targets, Hungarian matching and losses of the set-prediction head.

A prediction is ``[x, y, z, sin(heading), cos(heading)]`` in the search frame with 2-class
logits ``[background, foreground]``.

Targets: every level-1 cell whose centre lies inside the rotated ground-truth BEV footprint
adds one copy of the ground-truth box. When no cell centre falls inside (an object smaller
than a cell) but the box centre lies on the map, the cell nearest to the centre gives the one
copy; a box whose centre is off the map gives no target (every prediction is background).

Matching: ``scipy.optimize.linear_sum_assignment`` on the cost
``CLS_COST * focal + CENTER_COST * ||xyz - xyz_gt||_2 + ANGLE_COST * |wrap(heading - heading_gt)|``
where the focal term is the change in the sigmoid focal loss of both logits when the
prediction becomes foreground (positive minus negative cost, as in Deformable DETR).

Loss: ``CLS_WEIGHT * focal + REG_WEIGHT * L1``; the focal loss is summed over predictions and
both classes, the L1 over the matched predictions' 5 coordinates weighted by ``CODE_WEIGHTS``;
both are divided by the number of matched predictions in the batch (at least 1).
"""
import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from ...utils.box_utils import points_in_boxes_mask


def box_to_target(gt_boxes):
    """(B, 7) boxes -> (B, 5) ``[x, y, z, sin, cos]`` regression targets."""
    return torch.cat([gt_boxes[:, :3], gt_boxes[:, 6:7].sin(), gt_boxes[:, 6:7].cos()], dim=1)


def cells_in_footprint(gt_box, cell_centers, cell_size):
    """Indices of the cells that each carry one copy of ``gt_box``.

    Args:
        gt_box: (7,) array, search frame. cell_centers: (N, 2) cell centres (x, y).
        cell_size: (2,) cell extent (x, y), used to decide whether the box centre is on the map.
    Returns:
        (T,) int64 array of cell indices (sorted).
    """
    gt_box = np.asarray(gt_box, dtype=np.float64)
    pts = np.concatenate([cell_centers, np.full((len(cell_centers), 1), gt_box[2])], axis=1)
    inside = np.flatnonzero(points_in_boxes_mask(pts, gt_box[None])[:, 0])
    if inside.size:
        return inside.astype(np.int64)
    lo = cell_centers.min(axis=0) - np.asarray(cell_size) / 2
    hi = cell_centers.max(axis=0) + np.asarray(cell_size) / 2
    if np.all(gt_box[:2] >= lo) and np.all(gt_box[:2] < hi):
        return np.array([np.argmin(((cell_centers - gt_box[:2]) ** 2).sum(axis=1))], dtype=np.int64)
    return np.zeros(0, dtype=np.int64)


def sigmoid_focal_loss(logits, targets, alpha=0.25, gamma=2.0):
    """Element-wise sigmoid focal loss (no reduction); ``alpha`` weighs the positives."""
    prob = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction='none')
    p_t = prob * targets + (1 - prob) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * (1 - p_t) ** gamma * ce


def wrap_angle(angle):
    """Angle difference wrapped into [-pi, pi]."""
    return torch.atan2(angle.sin(), angle.cos())


class HungarianMatcher:
    """Config section ``MATCHER``: ``CLS_COST`` (2), ``CENTER_COST`` (5), ``ANGLE_COST`` (2 Car/Ped,
    1 Cyc/Van); ``alpha`` / ``gamma`` of the focal cost come from the loss config."""

    def __init__(self, cls_cost=2.0, center_cost=5.0, angle_cost=2.0, alpha=0.25, gamma=2.0):
        self.cls_cost, self.center_cost, self.angle_cost = float(cls_cost), float(center_cost), float(angle_cost)
        self.alpha, self.gamma = float(alpha), float(gamma)

    @torch.no_grad()
    def cost_matrix(self, logits, coords, gt_box, num_copies):
        """(Q, 2) logits, (Q, 5) coords, (7,) box -> (Q, num_copies) cost (all copies identical)."""
        def focal_cost(lg, positive):
            p = lg.sigmoid()
            if positive:
                return self.alpha * (1 - p) ** self.gamma * -(p + 1e-8).log()
            return (1 - self.alpha) * p ** self.gamma * -(1 - p + 1e-8).log()
        bg, fg = logits[:, 0], logits[:, 1]
        cls = (focal_cost(fg, True) - focal_cost(fg, False)) + (focal_cost(bg, False) - focal_cost(bg, True))
        center = (coords[:, :3] - gt_box[:3]).norm(dim=1)
        angle = wrap_angle(torch.atan2(coords[:, 3], coords[:, 4]) - gt_box[6]).abs()
        cost = self.cls_cost * cls + self.center_cost * center + self.angle_cost * angle
        return cost[:, None].expand(-1, num_copies)

    def __call__(self, logits, coords, gt_box, num_copies):
        """Indices (sorted, int64) of the predictions matched to the ``num_copies`` targets."""
        if num_copies == 0:
            return torch.zeros(0, dtype=torch.long, device=logits.device)
        cost = self.cost_matrix(logits, coords, gt_box, num_copies).float().cpu().numpy()
        rows, _ = linear_sum_assignment(cost)
        return torch.as_tensor(np.sort(rows), dtype=torch.long, device=logits.device)


class SetLoss:
    """Config section ``LOSS_CONFIG``: ``CLS_WEIGHT`` (2), ``REG_WEIGHT`` (5), ``CODE_WEIGHTS``
    ([1, 1, 1.5, 1, 1]), ``FOCAL_ALPHA`` (0.25), ``FOCAL_GAMMA`` (2)."""

    def __init__(self, cls_weight=2.0, reg_weight=5.0, code_weights=(1.0, 1.0, 1.5, 1.0, 1.0), alpha=0.25,
                 gamma=2.0):
        if len(code_weights) != 5:
            raise ValueError(f"CODE_WEIGHTS needs 5 values (x, y, z, sin, cos), got {list(code_weights)}")
        self.cls_weight, self.reg_weight = float(cls_weight), float(reg_weight)
        self.code_weights = [float(w) for w in code_weights]
        self.alpha, self.gamma = float(alpha), float(gamma)

    def __call__(self, logits, coords, matched, targets):
        """logits (B, Q, 2), coords (B, Q, 5), matched: list of B index tensors, targets (B, 5).

        Returns (loss, loss_cls, loss_reg, num_matched).
        """
        cls_target = torch.zeros_like(logits)
        cls_target[..., 0] = 1.0
        reg_terms = []
        for b, idx in enumerate(matched):
            cls_target[b, idx, 0] = 0.0
            cls_target[b, idx, 1] = 1.0
            reg_terms.append((coords[b, idx] - targets[b]).abs())
        num = sum(int(idx.numel()) for idx in matched)
        norm = max(num, 1)
        loss_cls = sigmoid_focal_loss(logits, cls_target, self.alpha, self.gamma).sum() / norm
        weights = coords.new_tensor(self.code_weights)
        loss_reg = (torch.cat(reg_terms, dim=0) * weights).sum() / norm
        loss = self.cls_weight * loss_cls + self.reg_weight * loss_reg
        return loss, loss_cls, loss_reg, num
