"""PE-PFE: PillarVFE with the pyramid encoding of PillarTrack applied to every point channel."""
import torch

from .pillar_vfe import PillarVFE


def pyramid_encode(features, bits):
    """Encode each channel ``f`` as ``[q_0, ..., q_{bits-1}, r]`` with scales ``2**bits ... 2``.

    ``q_0 = round(f / 2**bits)``, ``r = f - 2**bits * q_0``; then ``q_1 = round(r / 2**(bits-1))``,
    ``r -= 2**(bits-1) * q_1``; and so on down to scale 2; the last output is the residual ``r``.
    ``round`` is torch.round (halves to even). (..., C) -> (..., C * (bits + 1)), the outputs of
    one channel adjacent.
    """
    if bits < 1:
        raise ValueError(f"PyramidPillarVFE needs BITS >= 1, got {bits}")
    if features.requires_grad or torch.jit.is_tracing() or torch.onnx.is_in_onnx_export():
        return _pyramid_levels(features, bits)   # the in-place form below is for eager data only
    # each level computed in place in its contiguous slab of one buffer, then one interleaving
    # copy; scale * q is exact (q an integer, scale a power of 2), so this is the definition's
    # result bit for bit (_pyramid_levels)
    out = features.new_empty((bits + 1,) + features.shape)
    residual = out[bits]
    residual.copy_(features)
    for i in range(bits):
        scale = 2.0 ** (bits - i)
        torch.div(residual, scale, out=out[i])
        out[i].round_()
        residual.sub_(out[i], alpha=scale)
    return out.movedim(0, -1).flatten(-2)


def _pyramid_levels(features, bits):
    """:func:`pyramid_encode` as a list of levels stacked (autograd-friendly, the definition)."""
    residual = features
    levels = []
    for scale in (2.0 ** (bits - i) for i in range(bits)):
        q = torch.round(residual / scale)
        residual = residual - scale * q
        levels.append(q)
    levels.append(residual)
    return torch.stack(levels, dim=-1).flatten(-2)


class PyramidPillarVFE(PillarVFE):
    """PillarVFE config plus ``BITS`` (3: scales [8, 4, 2] and the residual, 4 outputs/channel)."""

    CONFIG_KEYS = {'BITS': int}

    def __init__(self, model_cfg, num_point_features, voxel_size, point_cloud_range, grid_size=None, **kwargs):
        self.bits = int(model_cfg.get('BITS', 3))
        super().__init__(model_cfg, num_point_features, voxel_size, point_cloud_range, grid_size, **kwargs)

    def num_encoded_features(self, num_point_channels):
        return num_point_channels * (self.bits + 1)

    def encode(self, features):
        return pyramid_encode(features, self.bits)
