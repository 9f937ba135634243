"""A stand-in for a tracker network in the tracking tests, the processor it runs with, and a
car-sized scan with its box."""
import numpy as np
import torch
from easydict import EasyDict

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.tracking.builder import build_processor

SIZE = np.array([4.0, 1.8, 1.5])


class CentroidNet(torch.nn.Module):
    """Test double of a tracker network: the box centre is the mean of the search points
    (search frame), with a wrong size on purpose, and the heading is the reference heading
    (``search_heading``) turned by ``turn``; records the template sizes it saw."""

    def __init__(self, foreground=True, turn=0.0):
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(1))
        self.foreground, self.turn = foreground, float(turn)
        self.calls, self.template_points = 0, []

    def forward(self, batch_dict):
        self.calls += 1
        out = []
        for branch in ('search', 'template'):
            d = batch_dict[branch]
            mask = torch.arange(d['voxels'].shape[1])[None] < d['voxel_num_points'][:, None]
            sums = torch.zeros(batch_dict['batch_size'], 4)
            counts = torch.zeros(batch_dict['batch_size'])
            sums.index_add_(0, d['voxel_coords'][:, 0], (d['voxels'] * mask[..., None]).sum(1))
            counts.index_add_(0, d['voxel_coords'][:, 0], mask.sum(1).float())
            out.append((sums, counts))
        (s_sum, s_cnt), (_, t_cnt) = out
        self.template_points.append(t_cnt.tolist())
        centre = s_sum[:, :3] / s_cnt[:, None]
        b = batch_dict['batch_size']
        heading = batch_dict['search_heading'][:, None] + self.turn
        batch_dict['pred_boxes'] = torch.cat([centre, torch.ones(b, 3), heading], 1)
        batch_dict['pred_scores'] = torch.ones(b)
        batch_dict['has_foreground'] = torch.full((b,), self.foreground)
        return batch_dict


def toy_processor():
    """The test-time pair processor of the KITTI Car data config."""
    cfg = cfg_from_yaml_file('cfgs/dataset_configs/kitti_tracking_car.yaml')
    cfg.DATA_PROCESSOR.MAX_NUMBER_OF_VOXELS = EasyDict(train=2048, test=2048)
    return build_processor(cfg)


def car_scan(centre, heading=0.3, n=400, seed=0, fill=1.0):
    """Points filling ``fill`` of a car-sized box at ``centre`` (no ground, so the centroid is
    the centre)."""
    rng = np.random.default_rng(seed)
    local = rng.uniform(-0.5, 0.5, (n, 3)) * SIZE * fill
    c, s = np.cos(heading), np.sin(heading)
    xyz = np.c_[local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c, local[:, 2]] + centre
    return np.c_[xyz, np.zeros(n)].astype(np.float32)


def car_box(centre, heading=0.3):
    return np.r_[centre, SIZE, heading]
