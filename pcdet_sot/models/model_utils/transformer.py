"""Attention blocks shared by the backbone, the CrossFPN neck and the set-prediction head.

Every attention here goes through :func:`multi_head_attention`, the one place where tokens are
split into heads and merged back:
``(B, N, C) -> (B, heads, N, C / heads) -> scaled_dot_product_attention -> transpose(1, 2)
-> (B, N, C)``, so heads and tokens are never mixed up.
"""
import functools
import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def multi_head_attention(q, k, v, num_heads, dropout_p=0.0):
    """Scaled dot-product attention over ``num_heads`` heads.

    Args:
        q: (B, Nq, C) projected queries; k: (B, Nk, C) keys; v: (B, Nk, Cv) values.
    Returns:
        (B, Nq, Cv) with the heads concatenated along channels (head-major).
    """
    bsz, n_q, dim = q.shape
    n_k, dim_v = k.shape[1], v.shape[2]
    if dim % num_heads or dim_v % num_heads:
        raise ValueError(f"channels {dim}/{dim_v} are not divisible by {num_heads} heads")
    if n_k == 1 and dropout_p == 0.0 and not (q.requires_grad or k.requires_grad):
        # softmax over a single key is exactly 1, so every query gets that key's value: the
        # kernel's values without the kernel (the 1 x 1 maps of the small configs). Not where q or
        # k need gradients: they would get none rather than zeros (DDP, weight decay)
        return v.expand(-1, n_q, -1)
    # unflatten / flatten rather than reshapes to computed sizes: a traced graph then does no
    # size arithmetic for them (hundreds of small operations per frame of the small models)
    q = q.unflatten(-1, (num_heads, -1)).transpose(1, 2)
    k = k.unflatten(-1, (num_heads, -1)).transpose(1, 2)
    v = v.unflatten(-1, (num_heads, -1)).transpose(1, 2)
    out = F.scaled_dot_product_attention(q, k, v, dropout_p=dropout_p)
    return out.transpose(1, 2).flatten(2)


class MultiHeadAttention(nn.Module):
    """Multi-head attention with separate q/k/v projections (queries and keys may differ).

    ``attn_dropout`` drops attention weights; it is 0 in every block here because a non-zero
    value forces PyTorch's slow "math" attention kernel (the blocks drop their outputs instead).
    """

    def __init__(self, dim, num_heads, attn_dropout=0.0, bias=True):
        super().__init__()
        self.num_heads = num_heads
        self.dropout = attn_dropout
        self.q_proj = nn.Linear(dim, dim, bias=bias)
        self.k_proj = nn.Linear(dim, dim, bias=bias)
        self.v_proj = nn.Linear(dim, dim, bias=bias)
        self.out_proj = nn.Linear(dim, dim, bias=bias)

    def forward(self, query, key, value):
        """query (B, Nq, C), key / value (B, Nk, C) -> (B, Nq, C)."""
        out = multi_head_attention(self.q_proj(query), self.k_proj(key), self.v_proj(value),
                                   self.num_heads, self.dropout if self.training else 0.0)
        return self.out_proj(out)


class FeedForward(nn.Module):
    def __init__(self, dim, hidden_dim, dropout=0.0):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden_dim), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(hidden_dim, dim), nn.Dropout(dropout))

    def forward(self, x):
        return self.net(x)


class SelfAttentionBlock(nn.Module):
    """Pre-LayerNorm self-attention + FFN; ``pos`` (same shape as x) is added to queries/keys."""

    def __init__(self, dim, num_heads, ffn_dim, dropout=0.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, ffn_dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x, pos=None):
        h = self.norm1(x)
        qk = h if pos is None else h + pos
        x = x + self.drop(self.attn(qk, qk, h))
        return x + self.ffn(self.norm2(x))


class CrossAttentionBlock(nn.Module):
    """Pre-LayerNorm cross-attention (queries x, keys/values memory) + FFN.

    ``with_self_attn`` puts a self-attention among the queries first (a DETR decoder layer).
    ``pos_x`` / ``pos_mem`` are added to queries / keys.
    """

    def __init__(self, dim, num_heads, ffn_dim, dropout=0.0, with_self_attn=False):
        super().__init__()
        self.norm_sa = nn.LayerNorm(dim) if with_self_attn else None
        self.self_attn = MultiHeadAttention(dim, num_heads) if with_self_attn else None
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, num_heads)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, ffn_dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x, memory, pos_x=None, pos_mem=None):
        if self.self_attn is not None:
            h = self.norm_sa(x)
            qk = h if pos_x is None else h + pos_x
            x = x + self.drop(self.self_attn(qk, qk, h))
        q = self.norm_q(x)
        kv = self.norm_kv(memory)
        x = x + self.drop(self.attn(q if pos_x is None else q + pos_x,
                                    kv if pos_mem is None else kv + pos_mem, kv))
        return x + self.ffn(self.norm_ffn(x))


class DropPath(nn.Module):
    """Stochastic depth: drops the whole residual branch per sample with probability ``p``."""

    def __init__(self, p=0.0):
        super().__init__()
        self.p = float(p)

    def forward(self, x):
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.dim() - 1)).bernoulli_(keep)
        return x * mask / keep

    def extra_repr(self):
        return f'p={self.p}'


def sine_embedding(coords, num_feats, temperature=10000.0):
    """Sine/cosine embedding of each coordinate.

    Args:
        coords: (..., K) values, typically normalised to [0, 1] and scaled by 2*pi by the caller.
        num_feats: even number of features per coordinate.
    Returns:
        (..., K * num_feats): per coordinate ``[sin(c / t_0), cos(c / t_0), sin(c / t_1), ...]``.
    """
    if num_feats % 2:
        raise ValueError(f"num_feats must be even, got {num_feats}")
    idx = torch.arange(num_feats // 2, dtype=coords.dtype, device=coords.device)
    freq = temperature ** (2 * idx / num_feats)
    angles = coords[..., None] / freq                        # (..., K, F/2)
    emb = torch.stack([angles.sin(), angles.cos()], dim=-1)  # (..., K, F/2, 2)
    return emb.flatten(-3)


def grid_sine_embedding(height, width, dim, device=None, dtype=torch.float32):
    """(H*W, dim) position embedding of a map's cells, row-major (token = row * W + col).

    One tensor per argument tuple, made once and shared (do not modify it in place): it is a
    constant of the traced graphs (pcdet_sot/inference/graphs.py) rather than work per call.
    """
    if dim % 4:
        raise ValueError(f"grid embedding width must be divisible by 4, got {dim}")
    return _grid_sine_embedding(int(height), int(width), int(dim), torch.device(device or 'cpu'), dtype)


@functools.lru_cache(maxsize=64)
def _grid_sine_embedding(height, width, dim, device, dtype):
    with torch.inference_mode(False), torch.no_grad():   # a plain tensor, usable in training too
        return _grid_embedding(height, width, dim, device, dtype)


def _grid_embedding(height, width, dim, device, dtype):
    ys = (torch.arange(height, device=device, dtype=dtype) + 0.5) / height
    xs = (torch.arange(width, device=device, dtype=dtype) + 0.5) / width
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing='ij')
    coords = torch.stack([grid_x, grid_y], dim=-1).reshape(-1, 2) * (2 * math.pi)
    return sine_embedding(coords, dim // 2)
