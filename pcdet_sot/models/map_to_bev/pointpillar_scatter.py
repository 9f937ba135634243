"""Scatter pillar features onto the dense BEV grid (OpenPCDet's PointPillarScatter interface)."""
import torch.nn as nn


class PointPillarScatter(nn.Module):
    """Config: ``NUM_BEV_FEATURES`` (the VFE's output width).

    batch_dict in: ``pillar_features`` (M, C), ``voxel_coords`` (M, 4) ``[sample, z, y, x]``,
    ``batch_size`` B. Out: ``spatial_features`` (B, C, ny, nx), zero where no pillar lies.
    The batch size is read from ``batch_size`` (not from the coordinates), so samples with no
    pillars, the last one included, get an all-zero map.
    """

    CONFIG_KEYS = {'NUM_BEV_FEATURES': int}

    def __init__(self, model_cfg, grid_size, **kwargs):
        super().__init__()
        self.model_cfg = model_cfg
        self.num_bev_features = int(model_cfg.NUM_BEV_FEATURES)
        self.nx, self.ny, self.nz = (int(v) for v in grid_size)
        if self.nz != 1:
            raise ValueError(f"PointPillarScatter needs a grid with one z cell (pillars), got grid_size {list(grid_size)}")

    def forward(self, batch_dict, **kwargs):
        features = batch_dict['pillar_features']
        coords = batch_dict['voxel_coords'].to(features.device).long()
        batch_size = int(batch_dict['batch_size'])
        if features.shape[1] != self.num_bev_features:
            raise ValueError(f"pillar_features have {features.shape[1]} channels, NUM_BEV_FEATURES is {self.num_bev_features}")
        if coords.shape[0]:
            lo = coords.new_tensor([0, 0, 0, 0])
            hi = coords.new_tensor([batch_size, self.nz, self.ny, self.nx])
            bad = ((coords < lo) | (coords >= hi)).any(dim=1)
            if bad.any():
                raise ValueError(f"voxel_coords {coords[bad][0].tolist()} outside [sample, z, y, x] < "
                                 f"{hi.tolist()} (batch_size, grid)")
        cells = self.ny * self.nx
        flat = features.new_zeros(batch_size * cells, self.num_bev_features)
        flat[coords[:, 0] * cells + coords[:, 2] * self.nx + coords[:, 3]] = features
        batch_dict['spatial_features'] = flat.view(batch_size, self.ny, self.nx, -1).permute(0, 3, 1, 2)
        return batch_dict
