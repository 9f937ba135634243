"""Comparing two ways of running a network: the fast path, bf16 or ONNX Runtime against PyTorch.

An untrained network is a poor witness: its classification and box-regression output layers
start at zero, so every query ties and every box is a cell centre, whatever the backbone
computed. :func:`randomize_untrained_layers` fills those layers (and the BatchNorm running
statistics) with noise first, so that differences upstream reach the boxes.
"""
import numpy as np
import torch
import torch.nn as nn


@torch.no_grad()
def randomize_untrained_layers(model, seed=0, std=0.05):
    """In place: every all-zero Linear weight / bias gets N(0, std^2) noise; BatchNorm layers
    get random running statistics and affine parameters. Returns ``model``."""
    gen = torch.Generator().manual_seed(int(seed))
    for module in model.modules():
        if isinstance(module, nn.Linear):
            for param in (module.weight, module.bias):
                if param is not None and not param.any():
                    param.copy_(torch.randn(param.shape, generator=gen) * std)
        elif isinstance(module, nn.modules.batchnorm._BatchNorm):
            size = module.num_features
            module.running_mean.copy_(torch.randn(size, generator=gen) * 0.5)
            module.running_var.copy_(torch.rand(size, generator=gen) * 1.5 + 0.5)
            if module.affine:
                module.weight.copy_(torch.rand(size, generator=gen) + 0.5)
                module.bias.copy_(torch.randn(size, generator=gen) * 0.1)
    return model


def box_differences(boxes_a, boxes_b, scores_a=None, scores_b=None):
    """Max abs differences of (N, 7) boxes: ``centre`` (metres, per coordinate), ``size`` and
    ``heading`` (radians, wrapped to [-pi, pi]), and ``score`` when both scores are given."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    if a.shape != b.shape:
        raise ValueError(f'box arrays differ in shape: {a.shape} vs {b.shape}')
    dh = np.abs((a[:, 6] - b[:, 6] + np.pi) % (2 * np.pi) - np.pi)
    out = {'centre': float(np.abs(a[:, :3] - b[:, :3]).max(initial=0.0)),
           'size': float(np.abs(a[:, 3:6] - b[:, 3:6]).max(initial=0.0)),
           'heading': float(dh.max(initial=0.0))}
    if scores_a is not None and scores_b is not None:
        out['score'] = float(np.abs(np.asarray(scores_a, np.float64) - np.asarray(scores_b, np.float64)).max(initial=0.0))
    return out


@torch.no_grad()
def reference_outputs(model, samples):
    """``model(batch_dict)`` (eval, the model's own forward) per sample: boxes (N, 7), has_foreground
    (N,), scores (N,)."""
    from ..datasets.processor.pair import PairProcessor, load_data_to_device

    device = next(model.parameters()).device
    model.eval()
    boxes, fg, scores = [], [], []
    for sample in samples:
        out = model(load_data_to_device(PairProcessor.collate_batch([sample]), device))
        boxes.append(out['pred_boxes'][0].float().cpu().numpy())
        fg.append(bool(out['has_foreground'][0]))
        scores.append(float(out['pred_scores'][0]))
    return np.stack(boxes), np.array(fg), np.array(scores)


def runner_parity(model, runner, samples):
    """Max abs differences between ``runner.predict`` (one sample per call) and the model's own
    forward, plus ``foreground_agree`` (fraction of samples with the same has_foreground)."""
    ref_boxes, ref_fg, ref_scores = reference_outputs(model, samples)
    outs = [runner.predict([s]) for s in samples]
    boxes = np.concatenate([o[0] for o in outs])
    fg = np.concatenate([o[1] for o in outs])
    scores = np.concatenate([o[2] for o in outs])
    diff = box_differences(ref_boxes, boxes, ref_scores, scores)
    diff['foreground_agree'] = float(np.mean(ref_fg == fg))
    return diff


def jittered_samples(processor, points, box, count, seed=0, jitter=1.0):
    """``count`` test-mode pairs from one scan: template = the points in ``box``, search centre =
    the box centre moved by up to ``jitter`` metres in x and y (``processor``: a
    :class:`~pcdet_sot.datasets.processor.pair.PairProcessor`)."""
    rng = np.random.default_rng(seed)
    template = processor.crop_template(points, box)
    samples = []
    for _ in range(count):
        center = processor.search_center(np.asarray(box[:3]) + np.r_[rng.uniform(-jitter, jitter, 2), 0.0])
        samples.append(processor.prepare_sample(template, processor.crop_search(points, center), box[3:6], center,
                                                search_heading=box[6]))
    return samples
