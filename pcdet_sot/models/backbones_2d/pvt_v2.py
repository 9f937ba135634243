"""PVTv2 backbone for BEV maps, applied with the same weights to the template and search maps.

Stage i: overlapping patch embedding (conv ``PATCH_SIZE[i]`` / ``PATCH_STRIDE[i]``, padding
k // 2, LayerNorm), ``DEPTHS[i]`` blocks of spatial-reduction attention (keys/values from a
conv with kernel = stride = ``SR_RATIOS[i]``) and an MLP with a 3x3 depthwise conv, then a
LayerNorm. Drop path grows linearly from 0 to ``DROP_PATH_RATE`` over all blocks.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..model_utils.conv_tokens import patch_conv, tokens_to_map
from ..model_utils.transformer import DropPath, multi_head_attention

_LIST_KEYS = ('DEPTHS', 'EMBED_DIMS', 'NUM_HEADS', 'MLP_RATIOS', 'SR_RATIOS', 'PATCH_SIZE', 'PATCH_STRIDE')


class OverlapPatchEmbed(nn.Module):
    def __init__(self, in_channels, dim, patch_size, stride):
        super().__init__()
        self.proj = nn.Conv2d(in_channels, dim, patch_size, stride, padding=patch_size // 2)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x):
        """(B, Cin, H, W) -> tokens (B, H'W', C), H', W'."""
        x = self.proj(x)
        # the sides as Python ints, for every block of the stage: a traced graph (one map size) then
        # does no size arithmetic for them (the batch stays a size of the input: dynamic in ONNX)
        height, width = (int(n) for n in x.shape[-2:])
        return self.norm(x.flatten(2).transpose(1, 2)), height, width


class SRAttention(nn.Module):
    """Multi-head attention whose keys/values come from a ``sr_ratio``-times reduced map.

    A map whose side is not a multiple of ``sr_ratio`` is zero-padded up to one first, so no
    token is dropped by the reduction.
    """

    def __init__(self, dim, num_heads, sr_ratio, qkv_bias=True, attn_drop=0.0, proj_drop=0.0):
        super().__init__()
        self.num_heads = num_heads
        self.attn_drop = attn_drop
        self.sr_ratio = sr_ratio
        self.q = nn.Linear(dim, dim, bias=qkv_bias)
        self.kv = nn.Linear(dim, 2 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.proj_drop = nn.Dropout(proj_drop)
        if sr_ratio > 1:
            self.sr = nn.Conv2d(dim, dim, sr_ratio, sr_ratio)
            self.norm = nn.LayerNorm(dim)

    def forward(self, x, height, width):
        q = self.q(x)
        src = x
        if self.sr_ratio > 1:
            fmap = tokens_to_map(x, height, width)
            pad_h, pad_w = (-height) % self.sr_ratio, (-width) % self.sr_ratio
            if pad_h or pad_w:
                fmap = F.pad(fmap, (0, pad_w, 0, pad_h))
            src = self.norm(patch_conv(fmap, self.sr))
        k, v = self.kv(src).chunk(2, dim=-1)
        out = multi_head_attention(q, k, v, self.num_heads, self.attn_drop if self.training else 0.0)
        return self.proj_drop(self.proj(out))


class DWConvMlp(nn.Module):
    def __init__(self, dim, hidden_dim, drop=0.0):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden_dim)
        self.dwconv = nn.Conv2d(hidden_dim, hidden_dim, 3, 1, 1, groups=hidden_dim)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_dim, dim)
        self.drop = nn.Dropout(drop)

    def forward(self, x, height, width):
        x = self.fc1(x)
        if height == width == 1 and torch.is_grad_enabled():
            x = depthwise_on_one_cell(x, self.dwconv)
        else:
            x = self.dwconv(tokens_to_map(x, height, width)).flatten(2).transpose(1, 2)
        x = self.drop(self.act(x))
        return self.drop(self.fc2(x))


def depthwise_on_one_cell(tokens, conv):
    """``conv`` (depthwise, odd kernel, padding k // 2) on a 1 x 1 map of ``tokens`` (B, 1, C): only
    the centre tap meets the cell (every other one reads padding), so the output is ``tokens * centre +
    bias``, the conv's result up to float rounding, with the same gradients (zero for the other taps).
    Used where gradients flow: oneDNN's depthwise backward took 4.9 ms for (8, 2048, 1, 1) against
    0.27 ms for this form (1 thread, docs/benchmarks.md "Training step profile"); inference keeps the
    conv (its graphs and outputs unchanged)."""
    k = conv.kernel_size[0]
    centre = conv.weight[:, 0, k // 2, k // 2]
    out = tokens * centre
    return out + conv.bias if conv.bias is not None else out


class PVTBlock(nn.Module):
    def __init__(self, dim, num_heads, mlp_ratio, sr_ratio, qkv_bias=True, drop=0.0, attn_drop=0.0,
                 drop_path=0.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SRAttention(dim, num_heads, sr_ratio, qkv_bias, attn_drop, drop)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = DWConvMlp(dim, int(dim * mlp_ratio), drop)
        self.drop_path = DropPath(drop_path)

    def forward(self, x, height, width):
        x = x + self.drop_path(self.attn(self.norm1(x), height, width))
        return x + self.drop_path(self.mlp(self.norm2(x), height, width))


class PVTv2Siamese(nn.Module):
    """Config: ``DEPTHS``, ``EMBED_DIMS``, ``NUM_HEADS``, ``MLP_RATIOS``, ``SR_RATIOS``,
    ``PATCH_SIZE`` ([7, 3, 3, 3]), ``PATCH_STRIDE`` ([4, 2, 2, 2]), ``DROP_PATH_RATE`` (0.1),
    ``DROP_RATE`` / ``ATTN_DROP_RATE`` (0), ``QKV_BIAS`` (True), ``SPATIAL_FEATURES_2D_LEVEL``
    (0: which stage's map is ``spatial_features_2d``).

    batch_dict in: ``spatial_features`` (B, Cin, ny, nx). Out: ``multi_scale_features``, a list
    with one (B, EMBED_DIMS[i], H_i, W_i) map per stage (strides ``feature_strides``), and
    ``spatial_features_2d``, the map of stage ``SPATIAL_FEATURES_2D_LEVEL`` (default the first,
    finest one, stride ``feature_strides[0]``) for an OpenPCDet dense head, which reads
    ``num_bev_features`` (= ``EMBED_DIMS`` of that stage) as its input width.
    """

    CONFIG_KEYS = {**{key: [int] for key in _LIST_KEYS}, 'MLP_RATIOS': [float], 'DROP_PATH_RATE': float,
                   'DROP_RATE': float, 'ATTN_DROP_RATE': float, 'QKV_BIAS': bool, 'SPATIAL_FEATURES_2D_LEVEL': int}

    def __init__(self, model_cfg, input_channels, **kwargs):
        super().__init__()
        self.model_cfg = model_cfg
        cfg = {k: list(model_cfg.get(k, d)) for k, d in
               (('PATCH_SIZE', [7, 3, 3, 3]), ('PATCH_STRIDE', [4, 2, 2, 2]))}
        for key in _LIST_KEYS[:5]:
            if key not in model_cfg:
                raise ValueError(f"BACKBONE_2D {model_cfg.get('NAME')} config needs {key}")
            cfg[key] = list(model_cfg[key])
        num_stages = len(cfg['DEPTHS'])
        wrong = {k: v for k, v in cfg.items() if len(v) != num_stages}
        if wrong:
            raise ValueError(f"BACKBONE_2D lists must all have {num_stages} entries (one per stage, like DEPTHS), got {wrong}")
        for dim, heads in zip(cfg['EMBED_DIMS'], cfg['NUM_HEADS']):
            if dim % heads:
                raise ValueError(f"BACKBONE_2D EMBED_DIMS {cfg['EMBED_DIMS']} not divisible by NUM_HEADS {cfg['NUM_HEADS']}")
        drop_path_rate = float(model_cfg.get('DROP_PATH_RATE', 0.1))
        drop = float(model_cfg.get('DROP_RATE', 0.0))
        attn_drop = float(model_cfg.get('ATTN_DROP_RATE', 0.0))
        qkv_bias = bool(model_cfg.get('QKV_BIAS', True))
        total = sum(cfg['DEPTHS'])
        rates = [drop_path_rate * i / (total - 1) if total > 1 else 0.0 for i in range(total)]

        self.patch_embeds, self.stages, self.norms = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        in_ch, start, stride = int(input_channels), 0, 1
        self.feature_strides = []
        for i in range(num_stages):
            dim = cfg['EMBED_DIMS'][i]
            self.patch_embeds.append(OverlapPatchEmbed(in_ch, dim, cfg['PATCH_SIZE'][i], cfg['PATCH_STRIDE'][i]))
            self.stages.append(nn.ModuleList([
                PVTBlock(dim, cfg['NUM_HEADS'][i], cfg['MLP_RATIOS'][i], cfg['SR_RATIOS'][i], qkv_bias, drop,
                         attn_drop, rates[start + j]) for j in range(cfg['DEPTHS'][i])]))
            self.norms.append(nn.LayerNorm(dim))
            start += cfg['DEPTHS'][i]
            stride *= cfg['PATCH_STRIDE'][i]
            self.feature_strides.append(stride)
            in_ch = dim
        self.num_channels_per_level = list(cfg['EMBED_DIMS'])
        self.output_level = int(model_cfg.get('SPATIAL_FEATURES_2D_LEVEL', 0))
        if not -num_stages <= self.output_level < num_stages:
            raise ValueError(f"BACKBONE_2D SPATIAL_FEATURES_2D_LEVEL={self.output_level} is not a stage index "
                             f"(the config has {num_stages} stages)")
        self.num_bev_features = self.num_channels_per_level[self.output_level]  # what OpenPCDet reads
        self.apply(_init_weights)

    def forward(self, batch_dict):
        x = batch_dict['spatial_features']
        outs = []
        for embed, blocks, norm in zip(self.patch_embeds, self.stages, self.norms):
            tokens, height, width = embed(x)
            for blk in blocks:
                tokens = blk(tokens, height, width)
            tokens = norm(tokens)
            x = tokens_to_map(tokens, height, width)
            outs.append(x)
        batch_dict['multi_scale_features'] = outs
        batch_dict['spatial_features_2d'] = outs[self.output_level]
        return batch_dict


def _init_weights(m):
    if isinstance(m, nn.Linear):
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Conv2d):
        fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
        nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
        if m.bias is not None:
            nn.init.zeros_(m.bias)
