"""CrossFPN: per-level cross-attention from search to template, then an FPN top-down path."""
import torch.nn as nn
import torch.nn.functional as F

from ..model_utils.conv_tokens import patch_conv, tokens_to_map
from ..model_utils.transformer import CrossAttentionBlock, grid_sine_embedding


class CrossFPN(nn.Module):
    """Config: ``NUM_CHANNELS`` (256), ``NUM_HEADS`` (8), ``FFN_DIM`` (256), ``DROPOUT`` (0),
    ``USE_POS_EMBED`` (True: a sine embedding of the cell position is added to queries and keys).

    Per level i: one 1x1 lateral conv (shared by both branches) to NUM_CHANNELS; a pre-LayerNorm
    cross-attention block with search tokens as queries and template tokens as keys/values;
    then top-down ``P_i += nearest_upsample(P_{i+1})`` and a 3x3 conv per level.

    batch_dict in: ``template`` / ``search`` ``multi_scale_features`` (lists of (B, C_i, H_i, W_i)).
    Out: ``fused_features``, a list of (B, NUM_CHANNELS, H_i, W_i) on the search grid.
    """

    CONFIG_KEYS = {'NUM_CHANNELS': int, 'NUM_HEADS': int, 'FFN_DIM': int, 'DROPOUT': float, 'USE_POS_EMBED': bool}

    def __init__(self, model_cfg, input_channels, feature_strides=None, **kwargs):
        super().__init__()
        self.model_cfg = model_cfg
        dim = int(model_cfg.get('NUM_CHANNELS', 256))
        heads = int(model_cfg.get('NUM_HEADS', 8))
        ffn = int(model_cfg.get('FFN_DIM', 256))
        dropout = float(model_cfg.get('DROPOUT', 0.0))
        self.use_pos_embed = bool(model_cfg.get('USE_POS_EMBED', True))
        self.lateral_convs = nn.ModuleList([nn.Conv2d(int(c), dim, 1) for c in input_channels])
        self.cross_blocks = nn.ModuleList([CrossAttentionBlock(dim, heads, ffn, dropout) for _ in input_channels])
        self.output_convs = nn.ModuleList([nn.Conv2d(dim, dim, 3, padding=1) for _ in input_channels])
        self.num_channels = dim
        self.num_levels = len(input_channels)
        self.feature_strides = list(feature_strides) if feature_strides is not None else None

    def _pos(self, tokens, height, width):
        if not self.use_pos_embed:
            return None
        return grid_sine_embedding(height, width, self.num_channels, tokens.device, tokens.dtype)[None]

    def forward(self, batch_dict):
        t_feats = batch_dict['template']['multi_scale_features']
        s_feats = batch_dict['search']['multi_scale_features']
        if len(t_feats) != self.num_levels or len(s_feats) != self.num_levels:
            raise ValueError(f"CrossFPN built for {self.num_levels} levels, got {len(t_feats)} template / "
                             f"{len(s_feats)} search maps")
        fused = []
        for lateral, block, t_map, s_map in zip(self.lateral_convs, self.cross_blocks, t_feats, s_feats):
            height, width = (int(n) for n in s_map.shape[2:])
            s_tokens, t_tokens = patch_conv(s_map, lateral), patch_conv(t_map, lateral)   # the 1x1 conv, as tokens
            out = block(s_tokens, t_tokens, self._pos(s_tokens, height, width), self._pos(t_tokens, *t_map.shape[2:]))
            fused.append(tokens_to_map(out, height, width))
        for i in range(self.num_levels - 2, -1, -1):
            fused[i] = fused[i] + F.interpolate(fused[i + 1], size=fused[i].shape[-2:], mode='nearest')
        batch_dict['fused_features'] = [conv(f) for conv, f in zip(self.output_convs, fused)]
        return batch_dict
