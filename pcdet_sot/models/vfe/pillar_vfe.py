"""PointPillars' pillar feature net (PFE), OpenPCDet-compatible.

Per point of a pillar: ``[x, y, z, r, ...]`` (the raw columns), the offset to the mean of the
pillar's points (3) and the offset to the pillar centre (3; centre = index * size + size / 2 +
range min), optionally its distance to the origin. Padded point slots are zeroed.

Two modes, chosen by config (docs/plugins.md, "OpenPCDet-exact PFE"):

- ours (default, the PillarTrack / SMAT configs): ``ACTIVATION: LeakyReLU`` (slope 0.01) and
  ``MASK_PADDED_SLOTS: True``: padded slots are left out of the BatchNorm statistics and of the
  max over points, so they can never win the max;
- OpenPCDet's ``PillarVFE``: ``ACTIVATION: ReLU`` and ``MASK_PADDED_SLOTS: False``: every
  slot of every pillar enters the BatchNorm statistics, the activation and the max (a padded
  zero slot becomes ``relu(BN(0))`` and can win), exactly as OpenPCDet computes it. With these
  two keys and an OpenPCDet PillarVFE's weights the outputs agree to float rounding.
"""
import torch
import torch.nn as nn

from .vfe_template import VFETemplate

_ABS_XYZ_KEYS = ('USE_ABSLOTE_XYZ', 'USE_ABSOLUTE_XYZ')  # OpenPCDet's spelling, and the correct one


def use_absolute_xyz(model_cfg):
    """``USE_ABSLOTE_XYZ`` (OpenPCDet's key) or its alias ``USE_ABSOLUTE_XYZ``; default True."""
    given = {k: model_cfg[k] for k in _ABS_XYZ_KEYS if k in model_cfg}
    if len(set(bool(v) for v in given.values())) > 1:
        raise ValueError(f"VFE config sets both {_ABS_XYZ_KEYS[0]} and {_ABS_XYZ_KEYS[1]} to different values: {given}")
    return bool(next(iter(given.values()))) if given else True


ACTIVATIONS = {'LeakyReLU': lambda: nn.LeakyReLU(0.01), 'ReLU': nn.ReLU}


def pfn_options(model_cfg):
    """``(activation name, mask padded slots)`` from ``ACTIVATION`` / ``MASK_PADDED_SLOTS``."""
    activation = model_cfg.get('ACTIVATION', 'LeakyReLU')
    if activation not in ACTIVATIONS:
        raise ValueError(f"VFE {model_cfg.get('NAME')}: ACTIVATION {activation!r} is not one of "
                         f"{', '.join(ACTIVATIONS)}")
    mask = model_cfg.get('MASK_PADDED_SLOTS', True)
    if not isinstance(mask, bool):
        raise ValueError(f"VFE {model_cfg.get('NAME')}: MASK_PADDED_SLOTS must be True or False, got {mask!r}")
    return activation, mask


class PFNLayer(nn.Module):
    """Linear (no bias with BN) -> BatchNorm1d(eps 1e-3, momentum 0.01) -> activation -> max.

    A non-last layer outputs ``out_channels`` per point: half per-point, half the pillar max.
    ``mask_padded_slots=False`` is OpenPCDet's PFNLayer (padded slots in the statistics and the max).
    """

    def __init__(self, in_channels, out_channels, use_norm=True, last_layer=False, activation='LeakyReLU',
                 mask_padded_slots=True):
        super().__init__()
        self.mask_padded_slots = mask_padded_slots
        self.last_vfe = last_layer
        if not last_layer:
            if out_channels % 2:
                raise ValueError(f"a non-last PFN layer needs an even width, got {out_channels}")
            out_channels //= 2
        self.linear = nn.Linear(in_channels, out_channels, bias=not use_norm)
        self.norm = nn.BatchNorm1d(out_channels, eps=1e-3, momentum=0.01) if use_norm else None
        self.act = ACTIVATIONS[activation]()

    def forward(self, inputs, mask):
        """inputs (M, P, Cin), mask (M, P) bool -> (M, 1, C) if last else (M, P, 2C)."""
        if not self.mask_padded_slots:
            return self.forward_all_slots(inputs)
        x = self.linear(inputs)
        valid = x[mask]                                   # (N_valid, C)
        if self.norm is not None and valid.shape[0] > 0:
            valid = self.norm(valid)
        valid = self.act(valid)
        x = x.new_full(x.shape, float('-inf'), dtype=valid.dtype)  # BatchNorm may run in fp32 under autocast
        x[mask] = valid
        x_max = x.max(dim=1, keepdim=True)[0]
        x_max = torch.where(torch.isfinite(x_max), x_max, torch.zeros_like(x_max))  # empty pillars
        if self.last_vfe:
            return x_max
        x = torch.where(mask[..., None], x, torch.zeros_like(x))
        return torch.cat([x, x_max.expand_as(x)], dim=2)

    def forward_valid(self, rows, pillar_index, num_pillars):
        """:meth:`forward` on the valid points only: ``rows`` (N, Cin) with their pillar index (N,)
        -> (M, 1, C) if last else (N, 2C) (the rows of the dense output's valid slots); the same values
        up to float rounding, an empty pillar 0. The training path of PillarVFE (``MASK_PADDED_SLOTS``)."""
        x = self.linear(rows)
        if self.norm is not None and x.shape[0] > 0:
            x = self.norm(x)
        x = self.act(x)
        index = pillar_index[:, None].expand_as(x)
        x_max = x.new_zeros(num_pillars, x.shape[1]).scatter_reduce(0, index, x, 'amax', include_self=False)
        if self.last_vfe:
            return x_max[:, None, :]
        return torch.cat([x, x_max[pillar_index]], dim=1)

    def forward_all_slots(self, inputs):
        """OpenPCDet's arithmetic: every slot through the BatchNorm (over pillars and slots, as
        its ``(M, C, P)`` call), the activation and the max; nothing masked."""
        x = self.linear(inputs)
        if self.norm is not None and x.shape[0] > 0:
            x = self.norm(x.permute(0, 2, 1)).permute(0, 2, 1)
        x = self.act(x)
        x_max = x.max(dim=1, keepdim=True)[0]
        if self.last_vfe:
            return x_max
        return torch.cat([x, x_max.expand_as(x)], dim=2)


class PillarVFE(VFETemplate):
    """Config: ``NUM_FILTERS`` (list), ``USE_NORM`` (True), ``WITH_DISTANCE`` (False),
    ``USE_ABSLOTE_XYZ`` / ``USE_ABSOLUTE_XYZ`` (True), ``ACTIVATION`` (``LeakyReLU``; OpenPCDet:
    ``ReLU``), ``MASK_PADDED_SLOTS`` (True; OpenPCDet: False), see the module docstring.

    batch_dict in: ``voxels`` (M, P, C) float, ``voxel_num_points`` (M,), ``voxel_coords``
    (M, 4) ``[sample, z, y, x]``. Out: ``pillar_features`` (M, NUM_FILTERS[-1]).
    """
    CONFIG_KEYS = {'NUM_FILTERS': [int], 'USE_NORM': bool, 'WITH_DISTANCE': bool, 'ACTIVATION': str,
                   'MASK_PADDED_SLOTS': bool, **{key: bool for key in _ABS_XYZ_KEYS}}

    def __init__(self, model_cfg, num_point_features, voxel_size, point_cloud_range, grid_size=None, **kwargs):
        super().__init__(model_cfg=model_cfg)
        if 'NUM_FILTERS' not in model_cfg or not model_cfg.NUM_FILTERS:
            raise ValueError(f"VFE config {model_cfg.get('NAME')} needs a non-empty NUM_FILTERS list")
        self.use_norm = bool(model_cfg.get('USE_NORM', True))
        self.with_distance = bool(model_cfg.get('WITH_DISTANCE', False))
        self.use_absolute_xyz = use_absolute_xyz(model_cfg)
        activation, self.mask_padded_slots = pfn_options(model_cfg)
        self.num_raw_features = int(num_point_features)
        self.num_point_channels = self.num_raw_features + 6 - (0 if self.use_absolute_xyz else 3) \
            + (1 if self.with_distance else 0)
        num_filters = [self.num_encoded_features(self.num_point_channels)] + list(model_cfg.NUM_FILTERS)
        self.pfn_layers = nn.ModuleList([
            PFNLayer(num_filters[i], num_filters[i + 1], self.use_norm, last_layer=(i == len(num_filters) - 2),
                     activation=activation, mask_padded_slots=self.mask_padded_slots)
            for i in range(len(num_filters) - 1)])
        self.register_buffer('voxel_size', torch.as_tensor(voxel_size, dtype=torch.float32).reshape(3),
                             persistent=False)
        self.register_buffer('range_min', torch.as_tensor(point_cloud_range, dtype=torch.float32)[:3],
                             persistent=False)
        self.num_out_features = num_filters[-1]

    def num_encoded_features(self, num_point_channels):
        """Width of the per-point features that enter the PFN (identity encoding here)."""
        return num_point_channels

    def encode(self, features):
        """Hook for an encoding of the (M, P, C) point features before the PFN (identity)."""
        return features

    def get_output_feature_dim(self):
        return self.num_out_features

    def check_voxels(self, voxels):
        """Raise unless ``voxels`` is (M, P, the config's point feature count)."""
        if voxels.dim() != 3 or voxels.shape[2] != self.num_raw_features:
            raise ValueError(f"voxels must be (M, P, {self.num_raw_features}), got {tuple(voxels.shape)}")

    def _branch_inputs(self, batch_dict):
        voxels = batch_dict['voxels']
        num_points = batch_dict['voxel_num_points'].to(voxels.device)
        coords = batch_dict['voxel_coords'].to(voxels.device)
        self.check_voxels(voxels)
        mask = torch.arange(voxels.shape[1], device=voxels.device)[None] < num_points[:, None]
        centre = coords[:, [3, 2, 1]].to(voxels.dtype) * self.voxel_size + self.voxel_size / 2 + self.range_min
        return voxels, num_points.clamp(min=1).to(voxels.dtype), mask, centre

    def _encoded(self, pts, f_cluster, f_center):
        parts = [pts if self.use_absolute_xyz else pts[..., 3:], f_cluster, f_center]
        if self.with_distance:
            parts.append(pts[..., :3].norm(dim=-1, keepdim=True))
        return self.encode(torch.cat(parts, dim=-1))

    def point_features(self, batch_dict):
        """The encoded per-point features ``(M, P, C_in)`` and the valid-point mask ``(M, P)``."""
        voxels, counts, mask, centre = self._branch_inputs(batch_dict)
        pts = voxels * mask[..., None].to(voxels.dtype)
        xyz = pts[..., :3]
        mean = xyz.sum(dim=1, keepdim=True) / counts[:, None, None]
        features = self._encoded(pts, xyz - mean, xyz - centre[:, None, :])
        features = features * mask[..., None].to(features.dtype)
        return features, mask

    def valid_point_features(self, batch_dict):
        """The rows ``point_features(batch_dict)[0][mask]`` computed on the valid points only:
        ``(N, C_in)`` features and each row's pillar index ``(N,)`` (equal up to float rounding;
        the inference fast path, ``TEST.FAST_PATH.SPARSE_VFE``)."""
        voxels, counts, mask, centre = self._branch_inputs(batch_dict)
        pillar_index = mask.nonzero()[:, 0]
        pts = voxels[mask]
        xyz = pts[:, :3]
        mean = xyz.new_zeros(voxels.shape[0], 3).index_add_(0, pillar_index, xyz) / counts[:, None]
        return self._encoded(pts, xyz - mean[pillar_index], xyz - centre[pillar_index]), pillar_index

    def forward(self, batch_dict, **kwargs):
        """Where gradients flow and padded slots are masked, the PFN runs on the valid points only
        (:meth:`PFNLayer.forward_valid`; the padded slots' work skipped: docs/benchmarks.md "Training
        step profile"); otherwise on the dense (M, P, C) slots (inference, OpenPCDet's arithmetic)."""
        if self.mask_padded_slots and torch.is_grad_enabled():
            features, pillar_index = self.valid_point_features(batch_dict)
            for pfn in self.pfn_layers:
                features = pfn.forward_valid(features, pillar_index, batch_dict['voxels'].shape[0])
        else:
            features, mask = self.point_features(batch_dict)
            for pfn in self.pfn_layers:
                features = pfn(features, mask)
        batch_dict['pillar_features'] = features.squeeze(1)
        return batch_dict
