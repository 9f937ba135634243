"""Set-prediction head: footprint targets, Hungarian matching, losses, decoding."""
import math

import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.models.heads import SetPredictionHead
from pcdet_sot.models.heads.set_matching import HungarianMatcher, SetLoss, cells_in_footprint

RANGE = [-2.0, -2.0, -3.0, 2.0, 2.0, 1.0]
VOXEL = [0.25, 0.25, 4.0]   # 16 x 16 pillars; level 1 (stride 4) = 4 x 4 cells of 1 m


def make_head(**cfg):
    base = dict(NAME='SetPredictionHead', HIDDEN_DIM=32, NUM_HEADS=4, FFN_DIM=64, NUM_ENCODER_LAYERS=1,
                NUM_DECODER_LAYERS=1, DROPOUT=0.0, NUM_PROPOSALS=6)
    base.update(cfg)
    return SetPredictionHead(EasyDict(base), input_channels=16, feature_strides=[4, 8, 16, 32],
                             point_cloud_range=np.array(RANGE), voxel_size=np.array(VOXEL))


def test_cell_centres_row_major():
    centres = make_head().cell_centers(4, 4).numpy()
    assert centres.shape == (16, 2)
    np.testing.assert_allclose(centres[0], [-1.5, -1.5])
    np.testing.assert_allclose(centres[1], [-0.5, -1.5])   # next column = next x
    np.testing.assert_allclose(centres[4], [-1.5, -0.5])   # next row = next y


def test_encoder_proposals_are_the_regression_plus_the_cell_origins():
    head = make_head().eval()
    raw = []
    head.enc_reg[-1].register_forward_hook(lambda module, inputs, output: raw.append(output))
    fused = [torch.randn(2, 16, 4 // 2 ** i or 1, 4 // 2 ** i or 1) for i in range(4)]
    with torch.no_grad():
        out = head.forward_network(fused)
    origins = head.proposal_origins(4, 4)
    centres = head.cell_centers(4, 4)
    assert torch.equal(origins, torch.cat([centres, torch.full((16, 1), -1.0), torch.zeros(16, 2)], dim=1))
    # bit for bit the concatenation it replaced: centres + x / y, the middle of the z range + z, sin, cos
    expected = torch.cat([centres[None] + raw[0][..., :2], -1.0 + raw[0][..., 2:3], raw[0][..., 3:]], dim=-1)
    assert torch.equal(out['enc_coords'], expected)
    # one shared constant per map size (the traced graphs' constant), a plain tensor usable in training
    with torch.inference_mode():
        assert head.proposal_origins(4, 4) is origins and not origins.is_inference()
    assert head.proposal_origins(2, 2).shape == (4, 5)


@pytest.mark.parametrize('box, cells', [
    # axis aligned: x in [-0.6, 1.6] -> columns 1..3, y in [-1.1, 0.1] -> row 1
    ([0.5, -0.5, -1.0, 2.2, 1.2, 1.5, 0.0], [5, 6, 7]),
    # the same box turned 90 deg: x in [-0.1, 1.1] -> column 2, y in [-1.6, 0.6] -> rows 0..2
    ([0.5, -0.5, -1.0, 2.2, 1.2, 1.5, math.pi / 2], [2, 6, 10]),
    # a thin box along the diagonal covers (-0.5, -0.5) and (0.5, 0.5), not (1.5, 1.5) or (0.5, -0.5)
    ([0.0, 0.0, -1.0, 3.0, 0.8, 1.5, math.pi / 4], [5, 10]),
    # smaller than a cell: no centre inside, the cell nearest to the box centre (0.5, 0.5) carries it
    ([0.9, 0.1, -1.0, 0.1, 0.1, 0.1, 0.3], [10]),
    # centre off the map: no target
    ([5.0, 5.0, -1.0, 1.0, 1.0, 1.0, 0.0], []),
])
def test_footprint_targets_hand_built(box, cells):
    head = make_head()
    centres = head.cell_centers(4, 4).numpy()
    assert cells_in_footprint(np.array(box), centres, np.array([1.0, 1.0])).tolist() == cells
    assert [c.tolist() for c in head.target_cells(torch.tensor([box]), (4, 4))] == [cells]


def matcher_case():
    gt = torch.tensor([0.5, -0.5, -1.0, 2.2, 1.2, 1.5, 0.0])
    at_gt = [0.5, -0.5, -1.0, 0.0, 1.0]
    coords = torch.tensor([at_gt,                              # q0: right place, confident
                           at_gt,                              # q1: right place, background logits
                           [2.5, -0.5, -1.0, 0.0, 1.0],        # q2: 2 m off, confident
                           [0.5, -0.5, -1.0, 1.0, 0.0]])       # q3: heading off by pi/2, confident
    logits = torch.tensor([[-3.0, 3.0], [3.0, -3.0], [-3.0, 3.0], [-3.0, 3.0]])
    return logits, coords, gt


def test_hungarian_assigns_cheapest_queries():
    logits, coords, gt = matcher_case()
    matcher = HungarianMatcher(cls_cost=2.0, center_cost=5.0, angle_cost=2.0)
    cost = matcher.cost_matrix(logits, coords, gt, 1)[:, 0]
    # same logits: the differences are the centre (5 x 2 m) and angle (2 x pi/2) terms
    assert (cost[2] - cost[0]).item() == pytest.approx(10.0, abs=1e-5)
    assert (cost[3] - cost[0]).item() == pytest.approx(math.pi, abs=1e-5)
    # hand-computed focal cost of q0: fg (p = sigmoid(3)) pos - neg, plus bg (p = sigmoid(-3)) neg - pos
    p, a = torch.sigmoid(torch.tensor(3.0)).item(), 0.25
    fg = a * (1 - p) ** 2 * -math.log(p) - (1 - a) * p ** 2 * -math.log(1 - p)
    bg = (1 - a) * (1 - p) ** 2 * -math.log(p) - a * p ** 2 * -math.log(1 - p)
    assert cost[0].item() == pytest.approx(2 * (fg + bg), abs=1e-4)
    assert cost[1].item() == pytest.approx(-2 * (fg + bg), abs=1e-4)
    # costs: q0 -5.5 < q3 -2.4 < q2 4.5 < q1 5.5
    assert matcher(logits, coords, gt, 1).tolist() == [0]
    assert matcher(logits, coords, gt, 2).tolist() == [0, 3]
    assert matcher(logits, coords, gt, 3).tolist() == [0, 2, 3]
    assert matcher(logits, coords, gt, 6).tolist() == [0, 1, 2, 3]   # more copies than queries
    assert matcher(logits, coords, gt, 0).tolist() == []
    # Cyclist / Van angle weight 1: the heading error now costs pi/2, still less than 10
    assert HungarianMatcher(angle_cost=1.0)(logits, coords, gt, 2).tolist() == [0, 3]


def test_angle_cost_wraps_across_plus_minus_pi():
    """A ground-truth heading of pi - 0.1 and predictions at -pi + 0.1 (0.2 rad away across the
    +-pi seam) and at pi - 0.6 (0.5 rad away, no seam): the wrapped difference is the cost, so
    the prediction across the seam is the cheaper one, by 2 x 0.3."""
    gt = torch.tensor([0.5, -0.5, -1.0, 2.2, 1.2, 1.5, math.pi - 0.1])
    across, near = -math.pi + 0.1, math.pi - 0.6
    coords = torch.tensor([[0.5, -0.5, -1.0, math.sin(h), math.cos(h)] for h in (gt[6].item(), across, near)])
    logits = torch.tensor([[-3.0, 3.0]] * 3)
    matcher = HungarianMatcher(cls_cost=2.0, center_cost=5.0, angle_cost=2.0)
    cost = matcher.cost_matrix(logits, coords, gt, 1)[:, 0]
    assert (cost[1] - cost[0]).item() == pytest.approx(2 * 0.2, abs=1e-5)
    assert (cost[2] - cost[0]).item() == pytest.approx(2 * 0.5, abs=1e-5)
    assert matcher(logits[1:], coords[1:], gt, 1).tolist() == [0]


def test_set_loss_hand_computed():
    loss_fn = SetLoss(cls_weight=2.0, reg_weight=5.0, code_weights=[1, 1, 1.5, 1, 1])
    logits = torch.zeros(1, 2, 2)                                   # every probability 0.5
    target = torch.tensor([[1.0, 2.0, -1.0, 0.0, 1.0]])
    coords = torch.stack([target[0] + torch.tensor([0.1, 0.0, 0.2, 0.0, 0.0]), target[0] + 3.0])[None]
    loss, cls, reg, num = loss_fn(logits, coords, [torch.tensor([0])], target)
    # focal at p = 0.5: (1 - 0.5)^2 ln 2 times alpha (positives) or 1 - alpha (negatives);
    # q0 (matched): fg positive, bg negative; q1: fg negative, bg positive
    assert cls.item() == pytest.approx(0.25 * math.log(2) * (0.25 + 0.75 + 0.75 + 0.25), abs=1e-6)
    assert reg.item() == pytest.approx(0.1 + 1.5 * 0.2, abs=1e-6)   # only the matched query, z weighted 1.5
    assert num == 1 and loss.item() == pytest.approx(2 * cls.item() + 5 * reg.item(), abs=1e-6)
    # Pedestrian weights [1.5, 1.5, 1.5, 1, 1]
    _, _, reg_ped, _ = SetLoss(code_weights=[1.5, 1.5, 1.5, 1, 1])(logits, coords, [torch.tensor([0])], target)
    assert reg_ped.item() == pytest.approx(1.5 * 0.1 + 1.5 * 0.2, abs=1e-6)
    with pytest.raises(ValueError, match='CODE_WEIGHTS'):
        SetLoss(code_weights=[1, 1, 1])


def test_decode_best_foreground_and_no_foreground():
    head = make_head().eval()
    def logit(p):
        return math.log(p / (1 - p))
    coords = torch.tensor([[[0.1, 0.2, -1.0, 1.0, 0.0], [9.0, 9.0, 9.0, 0.0, 1.0], [0.3, 0.3, -1.0, 0.0, -1.0]],
                           [[0.1, 0.2, -1.0, 1.0, 0.0], [0.5, 0.6, -0.9, 0.0, 1.0], [0.3, 0.3, -1.0, 0.0, -1.0]]])
    probs = torch.tensor([[[0.1, 0.9], [0.99, 0.95], [0.2, 0.6]],      # best foreground: q0 (q1 is background)
                          [[0.9, 0.1], [0.99, 0.5], [0.7, 0.2]]])      # nothing foreground
    out = head.decode({'dec_coords': coords, 'dec_logits': probs.clone().apply_(logit)},
                      torch.tensor([[4.0, 1.8, 1.5], [0.8, 0.6, 1.7]]))
    assert out['has_foreground'].tolist() == [True, False]
    np.testing.assert_allclose(out['pred_scores'].numpy(), [0.9, 0.5], atol=1e-5)
    np.testing.assert_allclose(out['pred_boxes'][0].numpy(), [0.1, 0.2, -1.0, 4.0, 1.8, 1.5, math.pi / 2], atol=1e-5)
    np.testing.assert_allclose(out['pred_boxes'][1].numpy(), [0.5, 0.6, -0.9, 0.8, 0.6, 1.7, 0.0], atol=1e-5)
    thresh = make_head(SCORE_THRESH=0.95).eval()
    strict = thresh.decode({'dec_coords': coords, 'dec_logits': probs.clone().apply_(logit)}, torch.ones(2, 3))
    assert strict['has_foreground'].tolist() == [False, False]


def fused(bsz=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(bsz, 16, s, s, generator=g) for s in (4, 2, 1, 1)]


def test_head_training_losses_and_inference_outputs():
    head = make_head(LOSS_CONFIG={'ENCODER_AUX_WEIGHT': 1.0}).train()
    gt = torch.tensor([[0.5, -0.5, -1.0, 2.2, 1.2, 1.5, 0.0], [0.0, 0.0, -1.0, 3.0, 0.8, 1.5, math.pi / 4]])
    out = head({'fused_features': fused(), 'gt_boxes': gt})
    tb = out['tb_dict']
    assert out['loss'].item() == pytest.approx(tb['dec_loss'] + tb['enc_loss'], rel=1e-5)
    assert tb['num_target_copies'] == pytest.approx(2.5)   # 3 cells and 2 cells
    assert tb['enc_num_matched'] == 5 and tb['dec_num_matched'] == 5
    hout = out['head_outputs']
    assert hout['enc_coords'].shape == (2, 16, 5) and hout['dec_coords'].shape == (2, 6, 5)
    out['loss'].backward()
    assert head.input_proj.weight.grad is not None and head.dec_cls.weight.grad.abs().sum() > 0
    no_aux = make_head(LOSS_CONFIG={'ENCODER_AUX_WEIGHT': 0.0}).train()
    no_aux.load_state_dict(head.state_dict())
    out2 = no_aux({'fused_features': fused(), 'gt_boxes': gt})
    assert out2['loss'].item() == pytest.approx(out2['tb_dict']['dec_loss'], rel=1e-5)
    head.eval()
    with torch.no_grad():
        pred = head({'fused_features': fused(), 'template_size': gt[:, 3:6]})
    assert pred['pred_boxes'].shape == (2, 7) and pred['has_foreground'].dtype == torch.bool
    torch.testing.assert_close(pred['pred_boxes'][:, 3:6], gt[:, 3:6])
    with pytest.raises(KeyError, match='template_size'):
        head({'fused_features': fused()})
    with pytest.raises(KeyError, match='gt_boxes'):
        head.train()({'fused_features': fused()})


def test_proposals_take_top_foreground_cells():
    head = make_head(NUM_PROPOSALS=3).eval()
    with torch.no_grad():
        head.enc_cls.bias.zero_()
        head.enc_cls.weight.zero_()
        head.enc_reg[-1].bias.copy_(torch.tensor([0.1, -0.1, 0.2, 0.0, 1.0]))
        out = head.forward_network(fused(1))
    logits = out['enc_logits'][0, :, 1]
    assert set(out['proposal_index'][0].tolist()) == set(logits.topk(3)[1].tolist())
    # proposals: cell centre + offset in xy, z from the middle of the z range (-1) + offset
    centres = head.cell_centers(4, 4)
    np.testing.assert_allclose(out['enc_coords'][0, :, :2].numpy(), (centres + torch.tensor([0.1, -0.1])).numpy(),
                               atol=1e-6)
    np.testing.assert_allclose(out['enc_coords'][0, :, 2].numpy(), -0.8, atol=1e-6)


# --------------------------------------------------------------------------- defaults and edges
def focal_reference(logits, targets, alpha=0.25, gamma=2.0):
    """-alpha_t (1 - p_t)^gamma log(p_t) for 0 / 1 targets, written out per element."""
    p = torch.sigmoid(logits.double())
    p_t = torch.where(targets > 0.5, p, 1 - p)
    alpha_t = torch.where(targets > 0.5, torch.full_like(p, alpha), torch.full_like(p, 1 - alpha))
    return -alpha_t * (1 - p_t) ** gamma * torch.log(p_t)


def test_sigmoid_focal_loss_defaults_are_alpha_quarter_gamma_two():
    from pcdet_sot.models.heads.set_matching import sigmoid_focal_loss

    logits = torch.tensor([[-2.0, 0.7], [1.5, -0.3], [3.0, -4.0]], dtype=torch.float64)
    targets = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(sigmoid_focal_loss(logits, targets), focal_reference(logits, targets))
    for gamma in (1.5, 3.0):   # an odd or fractional power tells 1 - p_t from p_t - 1
        torch.testing.assert_close(sigmoid_focal_loss(logits, targets, 0.4, gamma),
                                   focal_reference(logits, targets, 0.4, gamma))


def matcher_reference(logits, coords, gt, cls_w=2.0, center_w=5.0, angle_w=2.0, a=0.25, g=2.0):
    def pos(p):
        return a * (1 - p) ** g * -torch.log(p + 1e-8)

    def neg(p):
        return (1 - a) * p ** g * -torch.log(1 - p + 1e-8)
    fg, bg = torch.sigmoid(logits[:, 1]), torch.sigmoid(logits[:, 0])
    cls = pos(fg) - neg(fg) + neg(bg) - pos(bg)
    center = torch.sqrt(((coords[:, :3] - gt[:3]) ** 2).sum(1))
    diff = torch.atan2(coords[:, 3], coords[:, 4]) - gt[6]
    angle = torch.abs(torch.remainder(diff + math.pi, 2 * math.pi) - math.pi)
    return cls_w * cls + center_w * center + angle_w * angle


def test_matcher_default_cost_is_two_five_two_with_the_focal_epsilon():
    """Logits of +-18.42 (p within 1e-8 of 0 or 1, float64) make the 1e-8 inside each log count."""
    gt = torch.tensor([0.5, -0.5, -1.0, 2.2, 1.2, 1.5, 0.4], dtype=torch.float64)
    logits = torch.tensor([[-1.0, 2.0], [0.5, -0.5], [18.42, -18.42], [-18.42, 18.42]], dtype=torch.float64)
    heads = [0.4, 1.9, -2.5, 3.0]
    coords = torch.tensor([[0.5 + i, -0.5 - 0.3 * i, -1.0 + 0.2 * i, math.sin(h), math.cos(h)]
                           for i, h in enumerate(heads)], dtype=torch.float64)
    cost = HungarianMatcher().cost_matrix(logits, coords, gt, 2)
    assert cost.shape == (4, 2) and torch.equal(cost[:, 0], cost[:, 1])
    torch.testing.assert_close(cost[:, 0], matcher_reference(logits, coords, gt), rtol=1e-9, atol=1e-9)


def loss_reference(logits, coords, matched, targets, cls_w=2.0, reg_w=5.0, code=(1.0, 1.0, 1.5, 1.0, 1.0)):
    cls_target = torch.zeros_like(logits)
    cls_target[..., 0] = 1.0
    reg = coords.new_zeros(())
    for b, idx in enumerate(matched):
        for q in idx.tolist():
            cls_target[b, q] = torch.tensor([0.0, 1.0], dtype=logits.dtype)
            reg = reg + sum(w * abs(c - t) for w, c, t in zip(code, coords[b, q], targets[b]))
    norm = max(sum(len(i) for i in matched), 1)
    cls = focal_reference(logits, cls_target).sum() / norm
    return cls_w * cls + reg_w * reg / norm, cls, reg / norm


@pytest.mark.parametrize('matched', [[[1], []], [[0, 2], [1]], [[], []]])
def test_set_loss_defaults_on_unequal_probabilities(matched):
    """SetLoss() against the loss written out: weights 2 and 5, CODE_WEIGHTS [1, 1, 1.5, 1, 1],
    alpha 0.25, gamma 2; the normaliser is the number of matches (1 when there is none)."""
    g = torch.Generator().manual_seed(len(sum(matched, [])))
    logits = torch.randn(2, 3, 2, generator=g, dtype=torch.float64) * 2
    coords = torch.randn(2, 3, 5, generator=g, dtype=torch.float64)
    targets = torch.randn(2, 5, generator=g, dtype=torch.float64)
    idx = [torch.tensor(m, dtype=torch.long) for m in matched]
    loss, cls, reg, num = SetLoss()(logits, coords, idx, targets)
    ref_loss, ref_cls, ref_reg = loss_reference(logits, coords, idx, targets)
    assert num == len(sum(matched, []))
    torch.testing.assert_close(cls, ref_cls)
    torch.testing.assert_close(reg, ref_reg.to(reg.dtype))
    torch.testing.assert_close(loss, ref_loss.to(loss.dtype))


@pytest.mark.parametrize('centre, cells', [
    ((-2.0, 0.3), [8]),       # on the map's low x edge (inclusive): the nearest cell (-1.5, 0.5)
    ((-1.95, 0.3), [8]),      # just inside, left of the first cell centre
    ((-2.3, 0.3), []),        # off the map on the low side, by less than a cell
    ((1.95, -0.3), [7]),      # just inside the high x edge
    ((2.0, -0.3), []),        # on the high x edge: the map is [lo, hi), off
    ((2.3, -0.3), []),
    ((0.3, -2.3), []),        # x on the map, y off below
    ((0.3, 2.3), []),         # x on the map, y off above
    ((-1.9, 1.2), [12]),      # the nearest cell by both coordinates: (-1.5, 1.5)
])
def test_footprint_of_a_box_smaller_than_a_cell_at_the_map_edges(centre, cells):
    """A 0.1 m box holds no cell centre: it goes to the cell nearest its centre when the centre is
    on the map [-2, 2) x [-2, 2) (cells of 1 m centred at -1.5 ... 1.5), to none otherwise."""
    centres = make_head().cell_centers(4, 4).numpy()
    box = np.array([centre[0], centre[1], -1.0, 0.1, 0.1, 0.1, 0.0])
    assert cells_in_footprint(box, centres, np.array([1.0, 1.0])).tolist() == cells
