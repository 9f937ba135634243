"""Tracker3DTemplate: builds the network from the MODEL config and runs it on a pair batch.

``module_topology`` is built in order; each module is looked up by its section's ``NAME``
through :func:`pcdet_sot.registry.get_module`, and ``model_info_dict`` carries what the next
module needs:

==================== ================================================================
key                  set by
==================== ================================================================
num_rawpoint_features, num_point_features, grid_size, point_cloud_range, voxel_size  data_info
num_point_features   vfe (``get_output_feature_dim()``)
num_bev_features     map_to_bev
backbone_channels, backbone_strides   backbone_2d (one entry per scale)
num_fused_features, fused_strides     neck
==================== ================================================================

``vfe``, ``map_to_bev`` and ``backbone_2d`` run on the ``template`` and the ``search`` branch
dicts with the same weights; ``neck`` and ``head`` run on the top-level batch_dict.

:meth:`Tracker3DTemplate.steps` is the one walk of that topology: ``forward``,
:meth:`~Tracker3DTemplate.run_branch` / :meth:`~Tracker3DTemplate.run_pair` (which the inference
runner, the fast-path graphs and the ONNX export call, replacing some modules) all follow it, and
``module_inputs`` names the batch_dict keys each module reads (what a graph of it is fed):

============ ================================================== ============================
module       reads                                              writes
============ ================================================== ============================
vfe          ``voxels`` (M, P, C), ``voxel_num_points`` (M,),   ``pillar_features`` (M, C')
             ``voxel_coords`` (M, 4) ``[sample, z, y, x]``
map_to_bev   ``pillar_features``, ``voxel_coords``, ``batch_size`` ``spatial_features`` (B, C', ny, nx)
backbone_2d  ``spatial_features``                               ``multi_scale_features``: list of
                                                                (B, C_l, H_l, W_l)
neck         ``template.multi_scale_features``,                 ``fused_features``: list of
             ``search.multi_scale_features``                    (B, C, H_l, W_l)
head         ``fused_features``, ``template_size`` (B, 3)       ``pred_boxes`` (B, 7),
                                                                ``pred_scores`` (B,),
                                                                ``has_foreground`` (B,) bool
============ ================================================== ============================
"""
import contextlib
import logging

import numpy as np
import torch
import torch.nn as nn

from ...config_schema import Module
from ...datasets.processor.pair import BRANCHES
from ...registry import get_module
from ...utils.checkpoint import (check_identity, load_checkpoint, load_model_state, state_dict_report,
                                 summarise_report)

DATA_INFO_KEYS = ('point_cloud_range', 'voxel_size', 'grid_size', 'num_point_features')


class Tracker3DTemplate(nn.Module):
    module_topology = ['vfe', 'map_to_bev', 'backbone_2d', 'neck', 'head']
    branch_modules = ('vfe', 'map_to_bev', 'backbone_2d')
    pillar_modules = ('vfe', 'map_to_bev')   # branch modules whose shapes follow the pillar count
    module_inputs = {'vfe': ('voxels', 'voxel_num_points', 'voxel_coords'),
                     'map_to_bev': ('pillar_features', 'voxel_coords', 'batch_size'),
                     'backbone_2d': ('spatial_features',),
                     'neck': ('template.multi_scale_features', 'search.multi_scale_features'),
                     'head': ('fused_features', 'template_size')}   # module docstring
    _sections = {'vfe': ('VFE', 'VFE'), 'map_to_bev': ('MAP_TO_BEV', 'MAP_TO_BEV'),
                 'backbone_2d': ('BACKBONE_2D', 'BACKBONE_2D'), 'neck': ('NECK', 'NECK'), 'head': ('HEAD', 'HEAD')}
    CONFIG_KEYS = {section: Module(family) for section, family in _sections.values()}  # MODEL.VFE, ...

    def __init__(self, model_cfg, data_info):
        super().__init__()
        self.model_cfg = model_cfg
        missing = [k for k in DATA_INFO_KEYS if k not in data_info]
        if missing:
            raise KeyError(f"data_info lacks {missing}; it needs {list(DATA_INFO_KEYS)} "
                           f"(see pcdet_sot.datasets.processor.pillarize.data_info_from_config)")
        self.data_info = data_info
        self.module_list = self.build_networks()

    def build_networks(self):
        grid_size = np.asarray(self.data_info['grid_size']).astype(np.int64)
        model_info_dict = {
            'module_list': [],
            'num_rawpoint_features': int(self.data_info['num_point_features']),
            'num_point_features': int(self.data_info['num_point_features']),
            'grid_size': grid_size,
            'point_cloud_range': np.asarray(self.data_info['point_cloud_range'], dtype=np.float32),
            'voxel_size': np.asarray(self.data_info['voxel_size'], dtype=np.float32),
        }
        for name in self.module_topology:
            section = self._sections[name][0]
            if self.model_cfg.get(section) is None:
                raise KeyError(f"MODEL config ({self.model_cfg.get('NAME')}) needs a {section} section "
                               f"with a NAME; required sections: {[v[0] for v in self._sections.values()]}")
            if 'NAME' not in self.model_cfg[section]:
                raise KeyError(f"MODEL.{section} has no NAME")
            module, model_info_dict = getattr(self, f'build_{name}')(model_info_dict)
            self.add_module(name, module)
            model_info_dict['module_list'].append(module)
        return model_info_dict['module_list']

    def _get(self, name):
        section, family = self._sections[name]
        cfg = self.model_cfg[section]
        return cfg, get_module(family, cfg.NAME)

    def build_vfe(self, info):
        cfg, cls = self._get('vfe')
        module = cls(model_cfg=cfg, num_point_features=info['num_rawpoint_features'],
                     voxel_size=info['voxel_size'], point_cloud_range=info['point_cloud_range'],
                     grid_size=info['grid_size'])
        info['num_point_features'] = module.get_output_feature_dim()
        return module, info

    def build_map_to_bev(self, info):
        cfg, cls = self._get('map_to_bev')
        module = cls(model_cfg=cfg, grid_size=info['grid_size'])
        if module.num_bev_features != info['num_point_features']:
            raise ValueError(f"MAP_TO_BEV.NUM_BEV_FEATURES={module.num_bev_features} but the VFE outputs "
                             f"{info['num_point_features']} features")
        info['num_bev_features'] = module.num_bev_features
        return module, info

    def build_backbone_2d(self, info):
        cfg, cls = self._get('backbone_2d')
        module = cls(model_cfg=cfg, input_channels=info['num_bev_features'])
        info['backbone_channels'] = list(module.num_channels_per_level)
        info['backbone_strides'] = list(module.feature_strides)
        return module, info

    def build_neck(self, info):
        cfg, cls = self._get('neck')
        module = cls(model_cfg=cfg, input_channels=info['backbone_channels'],
                     feature_strides=info['backbone_strides'])
        info['num_fused_features'] = module.num_channels
        info['fused_strides'] = list(info['backbone_strides'])
        return module, info

    def build_head(self, info):
        cfg, cls = self._get('head')
        module = cls(model_cfg=cfg, input_channels=info['num_fused_features'], feature_strides=info['fused_strides'],
                     point_cloud_range=info['point_cloud_range'], voxel_size=info['voxel_size'],
                     grid_size=info['grid_size'])
        return module, info

    def steps(self):
        """The walk: ``(name, module, on_branch)`` in ``module_topology`` order; ``on_branch``: the
        module runs on each branch dict (``branch_modules``), else on the pair batch_dict."""
        return [(name, getattr(self, name), name in self.branch_modules) for name in self.module_topology]

    def run_branch(self, branch, replace=None, around=None, after=None):
        """The branch modules on one branch dict (``template`` or ``search``: ``voxels``,
        ``voxel_num_points``, ``voxel_coords``, ``batch_size``; adds what each writes, module
        docstring). ``replace``: ``{name: fn(module, branch) -> branch}`` run instead of a module;
        ``around(name)``: a context manager entered around each; ``after(name, branch) -> branch``:
        applied to each module's output."""
        return self._run_steps(branch, True, replace, around, after)

    def run_pair(self, batch_dict, replace=None, around=None, after=None):
        """The modules after the branches (neck, head) on the pair batch_dict (``template`` /
        ``search`` dicts with ``multi_scale_features``, ``template_size`` (B, 3) in eval); the
        arguments as in :meth:`run_branch`."""
        return self._run_steps(batch_dict, False, replace, around, after)

    def _run_steps(self, batch_dict, branch, replace, around, after):
        replace = replace or {}
        for name, module, on_branch in self.steps():
            if on_branch != branch:
                continue
            with around(name) if around is not None else contextlib.nullcontext():
                batch_dict = replace[name](module, batch_dict) if name in replace else module(batch_dict)
            batch_dict = after(name, batch_dict) if after is not None else batch_dict
        return batch_dict

    def forward(self, batch_dict):
        """Run the network on a pair batch (keys in docs/architecture.md).

        Training: returns ``(loss, tb_dict, disp_dict)``. Evaluation: returns the batch_dict
        with ``pred_boxes`` (B, 7) in the search frame (size = ``template_size``),
        ``pred_scores`` (B,) and ``has_foreground`` (B,) bool.
        """
        missing = [k for k in ('batch_size',) + BRANCHES if k not in batch_dict]
        if missing:
            raise KeyError(f"batch_dict lacks {missing}; a pair batch needs batch_size, template, search "
                           f"(+ template_size, search_center, and gt_boxes when training)")
        for _, module, on_branch in self.steps():
            if on_branch:
                for branch in BRANCHES:
                    batch_dict[branch] = module(batch_dict[branch])
            else:
                batch_dict = module(batch_dict)
        if self.training:
            tb_dict = dict(batch_dict['tb_dict'])
            return batch_dict['loss'], tb_dict, {'loss': tb_dict['loss']}
        return batch_dict

    # -- checkpoints --------------------------------------------------------------------------
    def load_state_report(self, state_dict):
        """Load the tensors whose name and shape match; returns ``{'missing', 'unexpected',
        'shape_mismatch', 'loaded'}`` (see :func:`pcdet_sot.utils.checkpoint.state_dict_report`)."""
        own = self.state_dict()
        report = state_dict_report(own, state_dict)
        usable = {k: v for k, v in state_dict.items() if k in own and own[k].shape == v.shape}
        own.update(usable)
        self.load_state_dict(own)
        report['loaded'] = len(usable)
        return report

    def load_params_from_file(self, filename, logger=None, to_cpu=False, strict=False, identity=None):
        """Load weights from an OpenPCDet-layout checkpoint (``model_state``); logs and returns the report.

        ``identity``: :func:`~pcdet_sot.utils.checkpoint.model_identity` of the config in use; a
        checkpoint trained for another class or MODEL section is loaded with a warning. With
        ``strict``, a checkpoint that does not match raises a short error (counts, first names,
        likely cause); without, the matching tensors are loaded and the rest summarised.
        """
        logger = logger or logging.getLogger(__name__)
        device = 'cpu' if to_cpu or not torch.cuda.is_available() else None
        state = load_checkpoint(filename, map_location=device)
        check_identity(state, identity, filename)
        if strict:
            load_model_state(self, state, filename, identity)
            report = dict(missing=[], unexpected=[], shape_mismatch=[], loaded=len(state['model_state']))
        else:
            report = self.load_state_report(state['model_state'])
        logger.info(f"loaded {report['loaded']}/{len(self.state_dict())} tensors from {filename} "
                    f"(checkpoint version {state.get('version')})")
        if any(report[k] for k in ('missing', 'unexpected', 'shape_mismatch')):
            logger.warning(f'{filename}: ' + summarise_report(report, len(self.state_dict())))
        return report

    def load_params_with_optimizer(self, filename, to_cpu=False, optimizer=None, logger=None):
        """Resume: weights (strict), optimizer state; returns ``(epoch, it)`` of the checkpoint."""
        logger = logger or logging.getLogger(__name__)
        device = 'cpu' if to_cpu or not torch.cuda.is_available() else None
        state = load_checkpoint(filename, map_location=device)
        load_model_state(self, state, filename)
        if optimizer is not None and state.get('optimizer_state') is not None:
            optimizer.load_state_dict(state['optimizer_state'])
        epoch, it = state.get('epoch'), state.get('it')
        logger.info(f"resumed from {filename}: epoch {epoch}, iteration {it}")
        return epoch, it
