"""ONNX export of a tracker network (batch 1) for a fixed pillar budget, and the padding that feeds it.

The exported graph takes one pair with each branch padded to ``pillar_budget`` pillars
(extra pillars have ``num_points`` 0 and are dropped by the scatter), and returns the
decoded box:

================================ =============================== ==================================
input                            shape                           meaning
================================ =============================== ==================================
template_voxels / search_voxels  (budget, P, C) float32          points per pillar, zero padded
template_num_points / search_... (budget,) int64                 0 for the padding pillars
template_coords / search_coords  (budget, 3) int64               (z, y, x) grid cell
template_size                    (1, 3) float32                  dx, dy, dz of the reference box
================================ =============================== ==================================

Outputs ``pred_boxes`` (1, 7) search frame, ``pred_scores`` (1,), ``has_foreground`` (1,) bool,
as the PyTorch model's. The default budget is ``min(MAX_NUMBER_OF_VOXELS.test, nx * ny)``:
pillars are distinct grid cells, so a branch never has more than ``nx * ny``.

The VFE runs densely (:func:`~pcdet_sot.inference.pfn.pfn_dense`) and the scatter
sends padding pillars to a spare row; the backbone, neck and head are the model's own modules.
The budget, grid and point layout are stored in the model's metadata (``pcdet_sot.*`` keys).
"""
import io
import warnings

import numpy as np
import torch
import torch.nn as nn

from ..datasets.processor.pair import BRANCHES
from ..datasets.processor.pillarize import Pillarizer, data_info_from_config
from .pfn import pfn_dense, pillar_vfe_family
from .tracing import quiet_trace

INPUT_NAMES = ('template_voxels', 'template_num_points', 'template_coords',
               'search_voxels', 'search_num_points', 'search_coords', 'template_size')
OUTPUT_NAMES = ('pred_boxes', 'pred_scores', 'has_foreground')
OPSET = 17


def default_pillar_budget(data_config):
    """``min(MAX_NUMBER_OF_VOXELS`` (test), ``nx * ny)`` of a DATA_CONFIG."""
    pillarizer = Pillarizer.from_config(data_config, training=False)
    nx, ny = (int(v) for v in pillarizer.grid_size[:2])
    return min(pillarizer.max_number_of_voxels, nx * ny)


def voxel_shape(data_config, budget):
    """``(budget, MAX_POINTS_PER_VOXEL, NUM_POINT_FEATURES)``: the ``*_voxels`` inputs of the graph."""
    info = data_info_from_config(data_config)
    return (int(budget), int(data_config.DATA_PROCESSOR.MAX_POINTS_PER_VOXEL), int(info['num_point_features']))


def pad_branch(branch, budget, where='branch'):
    """A ``prepare_sample`` branch (``voxels`` (M, P, C), ``voxel_coords`` (M, 3),
    ``voxel_num_points`` (M,)) padded to ``budget`` pillars: ``(voxels, num_points, coords)``."""
    voxels, coords, num = branch['voxels'], branch['voxel_coords'], branch['voxel_num_points']
    count = voxels.shape[0]
    if count > budget:
        raise ValueError(f"{where} has {count} pillars, more than the exported pillar budget {budget}; "
                         f"export with a larger pillar_budget")
    out_vox = np.zeros((budget,) + voxels.shape[1:], dtype=np.float32)
    out_vox[:count] = voxels
    out_num = np.zeros(budget, dtype=np.int64)
    out_num[:count] = num
    out_coords = np.zeros((budget, 3), dtype=np.int64)
    out_coords[:count] = coords
    return out_vox, out_num, out_coords


def onnx_feeds(sample, budget):
    """The input dict of the exported graph for one ``prepare_sample`` sample."""
    feeds = {}
    for branch in BRANCHES:
        vox, num, coords = pad_branch(sample[branch], budget, where=f'the {branch}')
        feeds.update({f'{branch}_voxels': vox, f'{branch}_num_points': num, f'{branch}_coords': coords})
    feeds['template_size'] = np.asarray(sample['template_size'], dtype=np.float32).reshape(1, 3)
    return feeds


def scatter_padded(pillar_features, coords, num_points, nx, ny):
    """(M, C) pillar features at (z, y, x) ``coords`` -> (1, C, ny, nx); pillars with
    ``num_points`` 0 go to a spare row that is cut off (no two real pillars share a cell)."""
    cells = nx * ny
    index = coords[:, 1] * nx + coords[:, 2]
    index = torch.where(num_points > 0, index, torch.full_like(index, cells))
    flat = pillar_features.new_zeros(cells + 1, pillar_features.shape[1])
    flat[index] = pillar_features
    return flat[:cells].reshape(1, ny, nx, -1).permute(0, 3, 1, 2)


class ExportableTracker(nn.Module):
    """A ``Tracker3DTemplate`` (eval) on the fixed-shape inputs of the module docstring."""

    def __init__(self, model):
        super().__init__()
        if not (hasattr(model, 'run_branch') and hasattr(model, 'run_pair')):
            raise TypeError(f'ONNX export needs a Tracker3DTemplate, got {type(model).__name__}')
        if not pillar_vfe_family(model.vfe):
            raise TypeError(f'ONNX export supports PillarVFE-family VFEs, got {type(model.vfe).__name__}')
        scatter = model.map_to_bev
        if not all(hasattr(scatter, k) for k in ('nx', 'ny', 'num_bev_features')):
            raise TypeError(f'ONNX export needs a PointPillarScatter-like MAP_TO_BEV, got {type(scatter).__name__}')
        self.model = model.eval()

    def _vfe(self, vfe, branch):
        features, mask = vfe.point_features(branch)
        branch['pillar_features'] = pfn_dense(vfe.pfn_layers, features, mask)
        return branch

    def _scatter(self, scatter, branch):
        branch['spatial_features'] = scatter_padded(branch['pillar_features'], branch['voxel_coords'][:, 1:],
                                                    branch['voxel_num_points'], scatter.nx, scatter.ny)
        return branch

    def forward(self, template_voxels, template_num_points, template_coords,
                search_voxels, search_num_points, search_coords, template_size):
        batch = {'batch_size': 1, 'template_size': template_size}
        replace = {'vfe': self._vfe, 'map_to_bev': self._scatter}
        for name, vox, num, coords in (('template', template_voxels, template_num_points, template_coords),
                                       ('search', search_voxels, search_num_points, search_coords)):
            coords4 = torch.cat([torch.zeros_like(coords[:, :1]), coords], dim=1)
            branch = {'voxels': vox, 'voxel_num_points': num, 'voxel_coords': coords4, 'batch_size': 1}
            batch[name] = self.model.run_branch(branch, replace)
        batch = self.model.run_pair(batch)
        return batch['pred_boxes'], batch['pred_scores'], batch['has_foreground']


def example_inputs(data_config, budget, seed=0):
    """Random pillars (a quarter of the budget per branch) in the exported input layout."""
    from ..models.model_utils.dummy_inputs import random_branch

    info = data_info_from_config(data_config)
    max_points = int(data_config.DATA_PROCESSOR.MAX_POINTS_PER_VOXEL)
    rng = np.random.default_rng(seed)
    sample = {}
    for name in BRANCHES:
        branch = random_branch(info, [max(1, budget // 4)], max_points, rng)
        sample[name] = {'voxels': branch['voxels'].numpy(), 'voxel_num_points': branch['voxel_num_points'].numpy(),
                        'voxel_coords': branch['voxel_coords'][:, 1:].numpy()}
    sample['template_size'] = np.array([3.9, 1.6, 1.5], dtype=np.float32)
    return onnx_feeds(sample, budget)


def export_onnx(model, data_config, f, pillar_budget=None, sample=None, opset=OPSET):
    """Export ``model`` (batch 1) to ``f`` (a path or a binary file object); returns the budget.

    ``sample``: a ``prepare_sample`` dict to trace with (default random pillars). The graph has
    no data-dependent branches, so any sample gives the same graph.
    """
    import onnx

    budget = int(pillar_budget or default_pillar_budget(data_config))
    feeds = onnx_feeds(sample, budget) if sample is not None else example_inputs(data_config, budget)
    shape = voxel_shape(data_config, budget)
    for branch in BRANCHES:   # the graph's input shapes are the traced sample's: they must be the tracker's
        if feeds[f'{branch}_voxels'].shape != shape:
            raise ValueError(f"the sample's {branch} pillars are {feeds[f'{branch}_voxels'].shape[1:]} (points, "
                             f"features), the config feeds {shape[1:]} (DATA_PROCESSOR.MAX_POINTS_PER_VOXEL, "
                             f"NUM_POINT_FEATURES): an ONNX file traced from it would refuse the tracker's input")
    device = next(model.parameters()).device
    args = tuple(torch.as_tensor(feeds[k], device=device) for k in INPUT_NAMES)
    wrapper = ExportableTracker(model).eval()
    buffer = io.BytesIO()
    with torch.no_grad(), quiet_trace():
        # torch.onnx's TorchScript exporter (the dynamo one needs onnxscript, not a dependency)
        # warns that it is deprecated; the tracer warns about shape-derived Python ints (the
        # shapes are fixed by the budget, so those are constants of the graph) and about
        # advanced indexing with negative indices (there are none).
        warnings.filterwarnings('ignore', message='Exporting aten::index operator')  # indices are >= 0
        torch.onnx.export(wrapper, args, buffer, input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES),
                          opset_version=opset, do_constant_folding=True, dynamo=False)
    proto = onnx.load_from_string(buffer.getvalue())
    info = data_info_from_config(data_config)
    meta = {'pcdet_sot.pillar_budget': budget,
            'pcdet_sot.max_points_per_voxel': int(data_config.DATA_PROCESSOR.MAX_POINTS_PER_VOXEL),
            'pcdet_sot.num_point_features': int(info['num_point_features']),
            'pcdet_sot.grid_size': ','.join(str(int(v)) for v in info['grid_size']),
            'pcdet_sot.model': type(model).__name__}
    for key, value in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, str(value)
    onnx.checker.check_model(proto)
    data = proto.SerializeToString()
    if hasattr(f, 'write'):
        f.write(data)
    else:
        with open(f, 'wb') as out:
            out.write(data)
    return budget
