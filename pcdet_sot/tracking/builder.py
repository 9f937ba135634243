"""From a config file and a checkpoint to a ready online tracker.

:func:`build_tracker` is the public entry point (``pcdet_sot.build_tracker``): a robot or
another repository only needs a model config and a checkpoint, no dataset on disk::

    tracker = pcdet_sot.build_tracker('cfgs/synthetic_models/pillartrack_small_car.yaml', 'ckpt.pth')
    tracker.init(points, box)
    box = tracker.track(next_points)
"""
from functools import partial

import torch

from ..config import cfg_from_list, cfg_from_yaml_file, set_experiment_names
from ..config_schema import OneOf
from ..datasets.processor import data_info_from_config
from ..datasets.processor.pair import PairProcessor
from ..inference import BACKENDS, build_runner
from ..inference.fast_path import FAST_PATH_KEYS
from ..utils.checkpoint import model_identity
from .baselines import build_baseline
from .motion import MOTION_MODELS, build_motion_model
from .online_tracker import DEFAULT_MAX_TEMPLATES, TEMPLATE_MODES, OnlineTracker
from .oracle import OracleTracker, check_oracles


#: every key of the TEST section (pcdet_sot.config_schema): the tracker's, and the runner's
#: (BACKEND, ONNX_FILE, ONNX_THREADS, FAST_PATH: pcdet_sot.inference)
TEST_KEYS = {'TEMPLATE_MODE': OneOf(*TEMPLATE_MODES), 'MOTION_MODEL': OneOf(*MOTION_MODELS), 'MAX_TEMPLATES': int,
             'BACKEND': OneOf(*BACKENDS),
             'ONNX_FILE': (str, None), 'ONNX_THREADS': (int, None), 'FAST_PATH': FAST_PATH_KEYS}


def default_device():
    return torch.device('cuda' if torch.cuda.is_available() else 'cpu')


def build_processor(data_config):
    """The test-mode :class:`PairProcessor` of ``data_config`` (crops, pillarization, collate)."""
    return PairProcessor(data_config, training=False)


def build_model(cfg, ckpt=None, device=None, logger=None):
    """The network of ``cfg.MODEL`` in eval mode on ``device``, weights from ``ckpt`` if given
    (strictly; a checkpoint trained for another class or MODEL section loads with a warning, see
    :func:`pcdet_sot.utils.checkpoint.check_identity`)."""
    from ..models import build_network

    identity = model_identity(cfg)
    model = build_network(cfg.MODEL, data_info_from_config(cfg.DATA_CONFIG))
    if ckpt is not None:
        model.load_params_from_file(str(ckpt), logger=logger, to_cpu=True, strict=True, identity=identity)
    return model.to(device or default_device()).eval()


def tracker_factory(cfg, model=None, processor=None, template_mode=None, baseline=None, backend=None, oracles=()):
    """A function returning a fresh tracker per tracklet, for the evaluator.

    ``baseline``: a name of :data:`~pcdet_sot.tracking.baselines.BASELINES` (then no model is
    needed); otherwise an :class:`OnlineTracker` over ``model`` / ``processor`` with
    ``template_mode`` (default ``cfg.TEST.TEMPLATE_MODE``, else ``first_and_previous``). The
    trackers share one network runner: ``backend`` (default ``cfg.TEST.BACKEND``, else
    ``torch``) and the ``TEST.FAST_PATH`` options (see :func:`pcdet_sot.inference.build_runner`).
    Their motion model is ``cfg.TEST.MOTION_MODEL`` (default ``none``, the paper's protocol);
    template mode ``all`` stacks at most ``cfg.TEST.MAX_TEMPLATES`` crops. ``oracles``: names of
    :data:`~pcdet_sot.tracking.oracle.ORACLES`: :class:`~pcdet_sot.tracking.oracle.OracleTracker`
    objects instead, which the evaluator gives each frame's ground truth.
    """
    if baseline is not None and oracles:
        raise ValueError(f"the oracles {', '.join(oracles)} run the network's tracker, not the baseline {baseline}")
    if baseline is not None:
        build_baseline(baseline)  # an unknown name fails here, not at the first tracklet
        return lambda: build_baseline(baseline)
    test_cfg = cfg.get('TEST', {})
    mode = template_mode or test_cfg.get('TEMPLATE_MODE', 'first_and_previous')
    motion = test_cfg.get('MOTION_MODEL', 'none')
    build_motion_model(motion)  # an unknown name fails here, not at the first tracklet
    runner = build_runner(cfg, model, backend=backend)
    max_templates = test_cfg.get('MAX_TEMPLATES', DEFAULT_MAX_TEMPLATES)
    tracker_class = partial(OracleTracker, oracles=check_oracles(oracles)) if oracles else OnlineTracker

    def make():
        return tracker_class(model, processor, mode, runner=runner, motion_model=motion, max_templates=max_templates)

    make()  # a bad TEST setting fails here, not at the first tracklet
    return make


def build_tracker(cfg_file, ckpt, device=None, template_mode=None, set_cfgs=None, backend=None):
    """An :class:`OnlineTracker` from a model config file and a checkpoint (``None``: random
    weights, for testing the plumbing). ``set_cfgs``: ``['KEY.SUB', 'value', ...]`` overrides.
    ``backend``: ``'torch'`` or ``'onnx'`` (ONNX Runtime; default ``TEST.BACKEND``). The
    dense graphs of batch 1 (``TEST.FAST_PATH.DENSE_ENGINE``) are built here, not in the
    first frames.
    """
    cfg = set_experiment_names(cfg_from_yaml_file(cfg_file), cfg_file)  # TAG: the checkpoint identity check
    if set_cfgs:
        cfg_from_list(list(set_cfgs), cfg)
    model = build_model(cfg, ckpt, device)
    tracker = tracker_factory(cfg, model, build_processor(cfg.DATA_CONFIG), template_mode, backend=backend)()
    if getattr(tracker.runner, 'graphs', None) is not None:
        tracker.runner.prepare((1,))
    return tracker

