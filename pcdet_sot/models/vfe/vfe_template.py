import torch.nn as nn


class VFETemplate(nn.Module):
    """Base of the voxel/pillar feature encoders (OpenPCDet's interface)."""

    def __init__(self, model_cfg, **kwargs):
        super().__init__()
        self.model_cfg = model_cfg

    def get_output_feature_dim(self):
        raise NotImplementedError

    def forward(self, batch_dict):
        """Reads ``voxels``, ``voxel_num_points``, ``voxel_coords``; writes ``pillar_features``."""
        raise NotImplementedError
