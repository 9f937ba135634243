"""Two-stage set-prediction head ("FusionDetr" of SMAT / PillarTrack).

1. The fused levels 2..L are resized (bilinear) to level 1, concatenated, reduced by a 1x1
   conv to ``HIDDEN_DIM`` and flattened to tokens (row-major, token = row * W1 + col).
2. Encoder: ``NUM_ENCODER_LAYERS`` self-attention blocks with a sine embedding of the cell
   position. Per token a proposal ``[x, y, z, sin, cos]`` (x, y = cell centre + offset, z = the
   middle of the z range + offset) and 2-class logits ``[background, foreground]``.
3. The ``NUM_PROPOSALS`` tokens with the highest foreground logit become the decoder queries:
   ``MLP([sine embedding of the 5 proposal values, token feature])``, both detached, with
   ``MLP(sine(x, y, z))`` as query position.
4. Decoder: ``NUM_DECODER_LAYERS`` blocks (self-attention, cross-attention to the encoder
   memory, FFN). Output: xyz offsets to the proposal, sin, cos, and 2-class logits.

Training adds ``loss`` and ``tb_dict`` (decoder loss + the same loss on all encoder proposals,
the latter times ``LOSS_CONFIG.ENCODER_AUX_WEIGHT``). Inference decodes the best-scoring
foreground query into ``(x, y, z, template size, atan2(sin, cos))``: a query is foreground when
its foreground probability exceeds its background probability and ``SCORE_THRESH``; when no
query is, ``has_foreground`` is False (the tracker then keeps the previous box) and the box of
the highest foreground score is still given.

The box arithmetic is float32 also under autocast (bf16 inference, AMP training): the output
layers (:meth:`SetPredictionHead.fp32_output_layers`: the last Linear of each box regression MLP
and the class Linear layers) run in fp32 on fp32 inputs, and cell centres, proposals, offsets and
the decoded boxes stay fp32, so a low-precision network changes the features the boxes come from,
not the rounding of the coordinates (bf16 rounds 2-4 m to 16 mm steps).
"""
import functools
import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..model_utils.conv_tokens import patch_conv
from ..model_utils.transformer import CrossAttentionBlock, SelfAttentionBlock, grid_sine_embedding, sine_embedding
from .set_matching import HungarianMatcher, SetLoss, box_to_target, cells_in_footprint


def cell_centers(pc_range, cell_size, height, width):
    """(H*W, 2) the centres (x, y) of a ``height`` x ``width`` grid of ``cell_size`` (2,) cells from
    the corner of ``pc_range`` (6,), row-major."""
    xs = pc_range[0] + (torch.arange(width, device=pc_range.device, dtype=pc_range.dtype) + 0.5) * cell_size[0]
    ys = pc_range[1] + (torch.arange(height, device=pc_range.device, dtype=pc_range.dtype) + 0.5) * cell_size[1]
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing='ij')
    return torch.stack([grid_x, grid_y], dim=-1).reshape(-1, 2)


@functools.lru_cache(maxsize=64)
def _proposal_origins(range_values, height, width, device, dtype):
    with torch.inference_mode(False), torch.no_grad():   # a plain tensor, usable in training too
        pc_range, cell_size = (torch.tensor(v, dtype=dtype, device=device) for v in range_values)
        centers = cell_centers(pc_range, cell_size, height, width)
        z_ref = (pc_range[2] + pc_range[5]) / 2
        return torch.cat([centers, z_ref.expand(len(centers), 1), torch.zeros_like(centers)], dim=1)


def mlp(in_dim, hidden_dim, out_dim, num_layers):
    layers = []
    dims = [in_dim] + [hidden_dim] * (num_layers - 1) + [out_dim]
    for i in range(num_layers):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < num_layers - 1:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class SetPredictionHead(nn.Module):
    """Config: ``HIDDEN_DIM`` (256), ``NUM_HEADS`` (8), ``FFN_DIM`` (2048), ``NUM_ENCODER_LAYERS``
    (8), ``NUM_DECODER_LAYERS`` (8), ``DROPOUT`` (0.1), ``NUM_PROPOSALS`` (64), ``SCORE_THRESH``
    (0), ``MATCHER`` (see :class:`HungarianMatcher`), ``LOSS_CONFIG`` (see :class:`SetLoss`,
    plus ``ENCODER_AUX_WEIGHT``, default 1).

    batch_dict in: ``fused_features`` (list of (B, C, H_i, W_i)); training: ``gt_boxes`` (B, 7);
    inference: ``template_size`` (B, 3). Out (training): ``loss``, ``tb_dict``; (inference):
    ``pred_boxes`` (B, 7) search frame, ``pred_scores`` (B,), ``has_foreground`` (B,) bool.
    Both: ``head_outputs`` with ``enc_coords`` (B, N, 5), ``enc_logits`` (B, N, 2),
    ``dec_coords`` (B, K, 5), ``dec_logits`` (B, K, 2), ``proposal_index`` (B, K).
    """

    CONFIG_KEYS = {'HIDDEN_DIM': int, 'NUM_HEADS': int, 'FFN_DIM': int, 'NUM_ENCODER_LAYERS': int,
                   'NUM_DECODER_LAYERS': int, 'DROPOUT': float, 'NUM_PROPOSALS': int, 'SCORE_THRESH': float,
                   'MATCHER': {'CLS_COST': float, 'CENTER_COST': float, 'ANGLE_COST': float},
                   'LOSS_CONFIG': {'CLS_WEIGHT': float, 'REG_WEIGHT': float, 'CODE_WEIGHTS': [float],
                                   'FOCAL_ALPHA': float, 'FOCAL_GAMMA': float, 'ENCODER_AUX_WEIGHT': float}}

    def __init__(self, model_cfg, input_channels, feature_strides, point_cloud_range, voxel_size, **kwargs):
        super().__init__()
        self.model_cfg = model_cfg
        dim = int(model_cfg.get('HIDDEN_DIM', 256))
        heads = int(model_cfg.get('NUM_HEADS', 8))
        ffn = int(model_cfg.get('FFN_DIM', 2048))
        dropout = float(model_cfg.get('DROPOUT', 0.1))
        self.num_proposals = int(model_cfg.get('NUM_PROPOSALS', 64))
        self.score_thresh = float(model_cfg.get('SCORE_THRESH', 0.0))
        self.hidden_dim = dim
        self.register_buffer('pc_range', torch.as_tensor(point_cloud_range, dtype=torch.float32).reshape(6),
                             persistent=False)
        voxel_size = torch.as_tensor(voxel_size, dtype=torch.float32).reshape(3)
        self.register_buffer('cell_size', voxel_size[:2] * float(feature_strides[0]), persistent=False)
        self._range_values = (tuple(self.pc_range.tolist()), tuple(self.cell_size.tolist()))   # float32 values, exact

        self.input_proj = nn.Conv2d(int(input_channels) * len(feature_strides), dim, 1)
        self.encoder = nn.ModuleList([SelfAttentionBlock(dim, heads, ffn, dropout)
                                      for _ in range(int(model_cfg.get('NUM_ENCODER_LAYERS', 8)))])
        self.enc_norm = nn.LayerNorm(dim)
        self.enc_reg = mlp(dim, dim, 5, 3)
        self.enc_cls = nn.Linear(dim, 2)
        self.sine_feats = 2 * max(dim // 8, 2)
        self.query_content = mlp(5 * self.sine_feats + dim, dim, dim, 2)
        self.query_pos = mlp(3 * self.sine_feats, dim, dim, 2)
        self.decoder = nn.ModuleList([CrossAttentionBlock(dim, heads, ffn, dropout, with_self_attn=True)
                                      for _ in range(int(model_cfg.get('NUM_DECODER_LAYERS', 8)))])
        self.dec_norm = nn.LayerNorm(dim)
        self.dec_reg = mlp(dim, dim, 5, 3)
        self.dec_cls = nn.Linear(dim, 2)

        loss_cfg = model_cfg.get('LOSS_CONFIG', {})
        match_cfg = model_cfg.get('MATCHER', {})
        alpha, gamma = float(loss_cfg.get('FOCAL_ALPHA', 0.25)), float(loss_cfg.get('FOCAL_GAMMA', 2.0))
        self.set_loss = SetLoss(loss_cfg.get('CLS_WEIGHT', 2.0), loss_cfg.get('REG_WEIGHT', 5.0),
                                loss_cfg.get('CODE_WEIGHTS', [1.0, 1.0, 1.5, 1.0, 1.0]), alpha, gamma)
        self.encoder_aux_weight = float(loss_cfg.get('ENCODER_AUX_WEIGHT', 1.0))
        self.matcher = HungarianMatcher(match_cfg.get('CLS_COST', 2.0), match_cfg.get('CENTER_COST', 5.0),
                                        match_cfg.get('ANGLE_COST', 2.0), alpha, gamma)
        self._init_weights()

    def _init_weights(self):
        prior = -math.log((1 - 0.01) / 0.01)  # foreground logit starts at p = 0.01
        for cls in (self.enc_cls, self.dec_cls):
            nn.init.zeros_(cls.weight)
            nn.init.constant_(cls.bias, 0.0)
            nn.init.constant_(cls.bias[1:], prior)
        for reg in (self.enc_reg, self.dec_reg):
            nn.init.zeros_(reg[-1].weight)
            nn.init.zeros_(reg[-1].bias)

    # -- geometry ---------------------------------------------------------------------------
    def cell_centers(self, height, width):
        """(H*W, 2) level-1 cell centres (x, y), row-major, in the search frame."""
        return cell_centers(self.pc_range, self.cell_size, height, width)

    def proposal_origins(self, height, width):
        """(H*W, 5) what each encoder token's regression is relative to: ``[cell x, cell y, middle of
        the z range, 0, 0]``; one tensor per map size, device and dtype, shared (a constant of the
        traced graphs, pcdet_sot/inference/graphs.py; do not modify it in place)."""
        return _proposal_origins(self._range_values, int(height), int(width), self.pc_range.device, self.pc_range.dtype)

    def normalize_coords(self, coords):
        """``[x, y, z, sin, cos]`` -> values in [0, 2*pi] for the sine embedding."""
        lo, hi = self.pc_range[:3], self.pc_range[3:]
        xyz = (coords[..., :3] - lo) / (hi - lo)
        return torch.cat([xyz, (coords[..., 3:] + 1) / 2], dim=-1) * (2 * math.pi)

    # -- network ----------------------------------------------------------------------------
    def fp32_output_layers(self):
        """The layers whose outputs are box coordinates or class logits: fp32 under autocast
        (:meth:`fp32_output`) and left fp32 by the int8 fast path (pcdet_sot/inference/quantize.py)."""
        return (self.enc_reg[-1], self.enc_cls, self.dec_reg[-1], self.dec_cls)

    @staticmethod
    def fp32_output(layer, feats):
        """``layer(feats)`` in float32, also inside an autocast region."""
        with torch.autocast(feats.device.type, enabled=False):
            return layer(feats.float())

    def regress(self, reg_mlp, feats):
        """``reg_mlp(feats)`` with its last Linear in fp32 (:meth:`fp32_output`): (..., 5) float32."""
        *hidden, last = reg_mlp
        for layer in hidden:
            feats = layer(feats)
        return self.fp32_output(last, feats)

    def forward_network(self, fused_features):
        level1 = fused_features[0]
        size = level1.shape[-2:]
        maps = [level1] + [F.interpolate(f, size=size, mode='bilinear', align_corners=False)
                           for f in fused_features[1:]]
        height, width = size
        tokens = patch_conv(torch.cat(maps, dim=1), self.input_proj)   # the 1x1 conv, as (B, HW, dim) tokens
        dim, dtype = tokens.shape[-1], tokens.dtype   # the dtype the network computes in (bf16 under autocast)
        pos = grid_sine_embedding(height, width, dim, tokens.device, dtype)[None]
        for blk in self.encoder:
            tokens = blk(tokens, pos)
        memory = self.enc_norm(tokens)

        # float32, as all box arithmetic below. The raw values plus the origins, written as the
        # subtraction of the negated origins (the same values): torch 2.13's oneDNN fusion
        # (the CPU runner's TorchScript graphs) fails to compile a Linear followed by the add of a constant
        enc_coords = self.regress(self.enc_reg, memory) - (-self.proposal_origins(height, width))
        enc_logits = self.fp32_output(self.enc_cls, memory)

        k = min(self.num_proposals, memory.shape[1])
        index = enc_logits[..., 1].topk(k, dim=1)[1]
        proposals = torch.gather(enc_coords, 1, index[..., None].expand(-1, -1, 5)).detach()
        feats = torch.gather(memory, 1, index[..., None].expand(-1, -1, dim)).detach()
        norm = self.normalize_coords(proposals)
        query = self.query_content(torch.cat([sine_embedding(norm, self.sine_feats).to(dtype), feats], dim=-1))
        query_pos = self.query_pos(sine_embedding(norm[..., :3], self.sine_feats).to(dtype))
        for blk in self.decoder:
            query = blk(query, memory, query_pos, pos)
        query = self.dec_norm(query)
        delta = self.regress(self.dec_reg, query)
        dec_coords = torch.cat([proposals[..., :3] + delta[..., :3], delta[..., 3:]], dim=-1)
        return {'enc_coords': enc_coords, 'enc_logits': enc_logits, 'dec_coords': dec_coords,
                'dec_logits': self.fp32_output(self.dec_cls, query), 'proposal_index': index,
                'grid_hw': (height, width)}

    def forward(self, batch_dict):
        """batch_dict in: ``fused_features`` (list of (B, C, H_l, W_l)); ``gt_boxes`` (B, 7) when
        training, ``template_size`` (B, 3) in eval. Out: ``head_outputs``; ``loss`` and ``tb_dict``
        when training, else ``pred_boxes`` (B, 7), ``pred_scores`` (B,), ``has_foreground`` (B,)."""
        return self.finish(batch_dict, self.network(batch_dict))

    def network(self, batch_dict):
        """:meth:`forward_network` of ``batch_dict['fused_features']``: the part the fast-path graphs
        trace (pcdet_sot/inference/graphs.py; :meth:`finish` runs eager)."""
        return self.forward_network(batch_dict['fused_features'])

    def finish(self, batch_dict, out):
        """``batch_dict`` with the network's outputs ``out`` as ``head_outputs``, and the loss
        (training) or the decoded box (eval)."""
        batch_dict['head_outputs'] = out
        if self.training:
            if 'gt_boxes' not in batch_dict:
                raise KeyError("the head is in training mode but batch_dict has no 'gt_boxes' (B, 7)")
            batch_dict['loss'], batch_dict['tb_dict'] = self.get_loss(out, batch_dict['gt_boxes'])
        else:
            if 'template_size' not in batch_dict:
                raise KeyError("inference needs batch_dict['template_size'] (B, 3) to decode the box size")
            batch_dict.update(self.decode(out, batch_dict['template_size']))
        return batch_dict

    # -- training ---------------------------------------------------------------------------
    def target_cells(self, gt_boxes, grid_hw):
        """Per sample the (T_b,) cells that carry a copy of its ground-truth box."""
        centers = self.cell_centers(*grid_hw).cpu().numpy()
        size = self.cell_size.cpu().numpy()
        boxes = gt_boxes.detach().float().cpu().numpy()
        return [cells_in_footprint(box, centers, size) for box in boxes]

    def get_loss(self, out, gt_boxes):
        if gt_boxes.dim() != 2 or gt_boxes.shape[1] < 7:
            raise ValueError(f"gt_boxes must be (B, 7) search-frame boxes, got {tuple(gt_boxes.shape)}")
        gt_boxes = gt_boxes[:, :7].to(out['enc_coords'])
        targets = box_to_target(gt_boxes)
        copies = [len(c) for c in self.target_cells(gt_boxes, out['grid_hw'])]
        tb_dict = {}
        total = 0.0
        for stage, weight in (('dec', 1.0), ('enc', self.encoder_aux_weight)):
            logits, coords = out[f'{stage}_logits'], out[f'{stage}_coords']
            matched = [self.matcher(logits[b], coords[b], gt_boxes[b], copies[b]) for b in range(len(copies))]
            loss, loss_cls, loss_reg, num = self.set_loss(logits, coords, matched, targets)
            total = total + weight * loss
            tb_dict.update({f'{stage}_loss': loss.item(), f'{stage}_loss_cls': loss_cls.item(),
                            f'{stage}_loss_reg': loss_reg.item(), f'{stage}_num_matched': num})
        tb_dict['num_target_copies'] = float(np.mean(copies))
        tb_dict['loss'] = total.item()
        return total, tb_dict

    # -- inference --------------------------------------------------------------------------
    @torch.no_grad()
    def decode(self, out, template_size):
        coords, probs = out['dec_coords'], out['dec_logits'].sigmoid()
        fg_score = probs[..., 1]
        is_fg = (fg_score > probs[..., 0]) & (fg_score > self.score_thresh)
        has_fg = is_fg.any(dim=1)
        ranked = torch.where(is_fg, fg_score, fg_score - 2.0)  # any foreground query beats all others
        best = ranked.argmax(dim=1)
        rows = torch.arange(coords.shape[0], device=coords.device)
        sel = coords[rows, best]
        heading = torch.atan2(sel[:, 3], sel[:, 4])
        boxes = torch.cat([sel[:, :3], template_size.to(sel)[:, :3], heading[:, None]], dim=1)
        return {'pred_boxes': boxes, 'pred_scores': fg_score[rows, best], 'has_foreground': has_fg}
