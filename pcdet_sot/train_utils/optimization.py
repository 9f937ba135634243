"""Optimizer and learning-rate schedule named by the ``OPTIMIZATION`` config section.

Keys read::

    OPTIMIZER: adamw | adam | sgd
    LR: 1.0e-4
    WEIGHT_DECAY: 0.05
    MOMENTUM: 0.9                # sgd only (default 0.9)
    BETAS: [0.9, 0.999]          # adam / adamw (default)
    SCHEDULER: multistep | cosine | onecycle   (default multistep)
    DECAY_STEP_LIST: [63, 69]    # multistep: epochs after which LR *= LR_DECAY
    LR_DECAY: 0.1
    LR_CLIP: 1.0e-7              # cosine: final LR (default 0)
    PCT_START: 0.4               # onecycle (default 0.4)
    DIV_FACTOR: 10               # onecycle (default 10)

Schedules are stepped once per iteration; epoch milestones are converted to iterations, so
resuming from an epoch checkpoint lands on the same LR as an uninterrupted run.

Adam and AdamW run fused (``fused=True``, one kernel over all parameters) where every parameter is
a float tensor on the CPU or a CUDA device: on the small KITTI replay Car (349 tensors, 1 thread)
the step took 5.4 ms against 23.4 ms for torch's per-tensor loop, the weights within 6e-8 of it
after 27 steps (tests/test_train_speed.py; docs/benchmarks.md "Training step profile").
"""
import torch
from torch.optim import lr_scheduler

OPTIMIZERS = ('adamw', 'adam', 'sgd')
SCHEDULERS = ('multistep', 'cosine', 'onecycle')
#: every key of the OPTIMIZATION section (pcdet_sot.config_schema): those above, the clipping of
#: the epoch loop (train_loop.py) and what tools/train.py reads
OPTIMIZATION_KEYS = {'OPTIMIZER': str, 'LR': float, 'WEIGHT_DECAY': float, 'MOMENTUM': float, 'BETAS': [float],
                     'SCHEDULER': str, 'DECAY_STEP_LIST': [int], 'LR_DECAY': float, 'LR_CLIP': float,
                     'PCT_START': float, 'DIV_FACTOR': float, 'GRAD_NORM_CLIP': (float, None),
                     'BATCH_SIZE_PER_GPU': int, 'NUM_EPOCHS': int, 'USE_AMP': bool, 'FIND_UNUSED_PARAMETERS': bool}


def build_optimizer(model, optim_cfg):
    name = str(optim_cfg.get('OPTIMIZER', 'adamw')).lower()
    lr = float(optim_cfg.LR)
    weight_decay = float(optim_cfg.get('WEIGHT_DECAY', 0.0))
    params = [p for p in model.parameters() if p.requires_grad]
    if name in ('adamw', 'adam'):
        betas = tuple(optim_cfg.get('BETAS', (0.9, 0.999)))
        cls = torch.optim.AdamW if name == 'adamw' else torch.optim.Adam
        return cls(params, lr=lr, weight_decay=weight_decay, betas=betas, fused=fused_ok(params) or None)
    if name == 'sgd':
        return torch.optim.SGD(params, lr=lr, weight_decay=weight_decay,
                               momentum=float(optim_cfg.get('MOMENTUM', 0.9)))
    raise ValueError(f"OPTIMIZATION.OPTIMIZER '{optim_cfg.get('OPTIMIZER')}' is unknown; "
                     f"valid: {', '.join(OPTIMIZERS)}")


def fused_ok(params):
    """Whether torch's fused Adam / AdamW takes ``params``: float tensors, all on the CPU or all on
    CUDA devices (and at least one)."""
    kinds = {p.device.type for p in params}
    return bool(params) and all(p.is_floating_point() for p in params) and (kinds == {'cpu'} or kinds == {'cuda'})


def build_scheduler(optimizer, optim_cfg, iters_per_epoch, total_epochs):
    """A per-iteration LR scheduler for ``total_epochs * iters_per_epoch`` iterations."""
    name = str(optim_cfg.get('SCHEDULER', 'multistep')).lower()
    total_iters = max(int(total_epochs) * int(iters_per_epoch), 1)
    if name == 'multistep':
        milestones = [int(e) * int(iters_per_epoch) for e in optim_cfg.get('DECAY_STEP_LIST', [])]
        return lr_scheduler.MultiStepLR(optimizer, milestones=milestones,
                                        gamma=float(optim_cfg.get('LR_DECAY', 0.1)))
    if name == 'cosine':
        return lr_scheduler.CosineAnnealingLR(optimizer, T_max=total_iters,
                                              eta_min=float(optim_cfg.get('LR_CLIP', 0.0)))
    if name == 'onecycle':
        return lr_scheduler.OneCycleLR(optimizer, max_lr=float(optim_cfg.LR), total_steps=total_iters,
                                       pct_start=float(optim_cfg.get('PCT_START', 0.4)),
                                       div_factor=float(optim_cfg.get('DIV_FACTOR', 10.0)))
    raise ValueError(f"OPTIMIZATION.SCHEDULER '{optim_cfg.get('SCHEDULER')}' is unknown; "
                     f"valid: {', '.join(SCHEDULERS)}")
