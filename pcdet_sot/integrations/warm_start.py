"""Warm start a tracker from another network's checkpoint, module by module.

``tools/train.py --pretrained_model FILE`` calls :func:`warm_start`. ``FILE`` is a checkpoint
in OpenPCDet's layout (a dict with ``model_state``): an OpenPCDet detector's (e.g. PointPillars
trained with OpenPCDet's ``tools/train.py``) or one of ours. The tensors are grouped by the
tracker's top-level modules (``vfe``, ``map_to_bev``, ``backbone_2d``, ``neck``, ``head``): a
module is taken only when the checkpoint holds every one of its tensors with the same shape, so
no module is left half loaded. The rest is left, with the reason:

- ``not in the tracker``: checkpoint tensors under a name the tracker has no module for
  (OpenPCDet's ``dense_head.*``, ``global_step``);
- ``shape``: a tensor of the module differs in shape (e.g. OpenPCDet's PillarVFE into our
  PyramidPillarVFE, whose first Linear is 4x wider);
- ``missing``: the checkpoint lacks some of the module's tensors (another architecture under
  the same module name, e.g. OpenPCDet's BaseBEVBackbone against our PVTv2Siamese);
- ``not in the checkpoint``: the module keeps its initial weights.

An OpenPCDet PillarVFE's weights compute OpenPCDet's features only in our OpenPCDet-exact mode
(``ACTIVATION: ReLU``, ``MASK_PADDED_SLOTS: False``, see ``pcdet_sot/models/vfe/pillar_vfe.py``);
when such weights land in a VFE of the other mode, a warning says so. The checkpoint is read with
``torch.load(weights_only=True)``: loading it runs no code.
"""
import logging
import pickle
from pathlib import Path

import torch

from ..utils.checkpoint import unwrap_model

OPENPCDET_VERSION_PREFIX = 'pcdet+'  # OpenPCDet's checkpoint_state writes 'pcdet+<version>'


def read_model_state(filename):
    """``(model_state, version)`` of a checkpoint file (``{'model_state': ..., 'version': ...}``)."""
    filename = Path(filename)
    if not filename.is_file():
        raise FileNotFoundError(f"pretrained checkpoint not found: {filename}")
    try:
        state = torch.load(filename, map_location='cpu', weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError) as err:
        raise RuntimeError(f"cannot read pretrained checkpoint {filename} (read with weights_only=True): {err}") from err
    if not isinstance(state, dict) or not isinstance(state.get('model_state'), dict):
        raise RuntimeError(f"{filename} holds no 'model_state' dict: not a checkpoint in OpenPCDet's layout "
                           f"(top-level keys: {sorted(state) if isinstance(state, dict) else type(state).__name__})")
    return state['model_state'], str(state.get('version'))


def plan_warm_start(model, model_state):
    """What :func:`warm_start` does: ``{'taken': {module: [keys]}, 'left': [(name, reason, [keys])]}``.

    ``module`` is a top-level child of ``model``; a ``left`` entry names such a module, or the
    first name component of checkpoint tensors that the tracker has no place for.
    """
    own = model.state_dict()
    taken, left = {}, []
    for module, _ in model.named_children():
        keys = [k for k in own if k.split('.', 1)[0] == module]
        if not keys:
            continue
        absent = [k for k in keys if k not in model_state]
        mismatched = [f'{k}: checkpoint {tuple(model_state[k].shape)} vs tracker {tuple(own[k].shape)}'
                      for k in keys if k in model_state and model_state[k].shape != own[k].shape]
        if len(absent) == len(keys):
            left.append((module, 'not in the checkpoint', keys))
        elif mismatched:
            left.append((module, 'shape', mismatched))
        elif absent:
            left.append((module, 'missing', absent))
        else:
            taken[module] = keys
    foreign = {}
    for key in model_state:
        if key not in own:
            foreign.setdefault(key.split('.', 1)[0], []).append(key)
    left += [(name, 'not in the tracker', keys) for name, keys in foreign.items()]
    return {'taken': taken, 'left': left}


def _vfe_mode_warning(model, taken, version):
    vfe = getattr(model, 'vfe', None)
    if 'vfe' not in taken or not version.startswith(OPENPCDET_VERSION_PREFIX) or not hasattr(vfe, 'pfn_layers'):
        return None
    if all(not layer.mask_padded_slots and isinstance(layer.act, torch.nn.ReLU) for layer in vfe.pfn_layers):
        return None
    return ("the VFE weights come from an OpenPCDet checkpoint, but the tracker's VFE is not in OpenPCDet's mode: "
            "with MODEL.VFE.ACTIVATION: ReLU and MODEL.VFE.MASK_PADDED_SLOTS: False it computes OpenPCDet's "
            "features; as configured the same weights compute other ones (fine-tuning adapts them)")


def warm_start(model, filename, logger=None):
    """Load the whole modules of ``filename`` that fit ``model``; log and return the plan of
    :func:`plan_warm_start`, plus ``'warnings'``."""
    logger = logger or logging.getLogger(__name__)
    model = unwrap_model(model)
    model_state, version = read_model_state(filename)
    plan = plan_warm_start(model, model_state)
    own = model.state_dict()
    for keys in plan['taken'].values():
        own.update({k: model_state[k] for k in keys})
    model.load_state_dict(own, strict=True)

    logger.info(f"warm start from {filename} (checkpoint version {version}): took "
                f"{', '.join(plan['taken']) or 'no module'}")
    for module, keys in plan['taken'].items():
        logger.info(f"  taken {module}: {len(keys)} tensors: {', '.join(keys)}")
    for module, reason, keys in plan['left']:
        logger.info(f"  left {module} ({reason}): {len(keys)} tensors: {', '.join(keys)}")
    plan['warnings'] = [w for w in (_vfe_mode_warning(model, plan['taken'], version),) if w]
    for warning in plan['warnings']:
        logger.warning(warning)
    return plan
