"""Training checkpoints: OpenPCDet's file layout, written atomically.

A checkpoint is ``<ckpt_dir>/checkpoint_epoch_N.pth`` holding a dict with ``epoch``, ``it``,
``model_state``, ``optimizer_state``, ``scheduler_state``, ``scaler_state`` and ``version``.
It is written to a temporary file in the same folder and moved into place with
``os.replace``, so a crash mid-write never leaves a truncated checkpoint under the final name.
"""
import logging
import os
import pickle
import re
import tempfile
import warnings
from pathlib import Path

import torch

from ..version import __version__

CKPT_PATTERN = re.compile(r'^checkpoint_epoch_(\d+)\.pth$')


def model_state_to_cpu(model_state):
    return {k: v.detach().cpu() for k, v in model_state.items()}


def unwrap_model(model):
    """The module inside DistributedDataParallel / DataParallel (the model itself otherwise)."""
    return model.module if isinstance(model, (torch.nn.parallel.DistributedDataParallel,
                                              torch.nn.DataParallel)) else model


def checkpoint_state(model=None, optimizer=None, epoch=None, it=None, scheduler=None, scaler=None):
    """The dict :func:`save_checkpoint` writes; weights are moved to CPU."""
    return {
        'epoch': epoch,
        'it': it,
        'model_state': model_state_to_cpu(unwrap_model(model).state_dict()) if model is not None else None,
        'optimizer_state': optimizer.state_dict() if optimizer is not None else None,
        'scheduler_state': scheduler.state_dict() if scheduler is not None else None,
        'scaler_state': scaler.state_dict() if scaler is not None else None,
        'version': f'pcdet_sot+{__version__}',
    }


def _current_umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_checkpoint(state, filename):
    """Write ``state`` to ``filename`` atomically (temp file in the same folder + ``os.replace``)."""
    filename = Path(filename)
    filename.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f'.{filename.name}.', suffix='.tmp', dir=filename.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp_name, 0o666 & ~_current_umask())  # mkstemp creates 0600
        os.replace(tmp_name, filename)
    except BaseException:
        if os.path.exists(tmp_name):
            os.remove(tmp_name)
        raise
    return filename


def load_checkpoint(filename, map_location='cpu'):
    """Read a checkpoint dict; a clear error for a missing or unreadable file."""
    filename = Path(filename)
    if not filename.is_file():
        raise FileNotFoundError(f"checkpoint not found: {filename}")
    try:
        state = torch.load(filename, map_location=map_location, weights_only=False)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError) as err:
        raise RuntimeError(f"cannot read checkpoint {filename}: {err}") from err
    if not isinstance(state, dict) or 'model_state' not in state:
        raise RuntimeError(f"{filename} is not a pcdet_sot checkpoint (no 'model_state' key)")
    return state


def checkpoint_epoch(path):
    """Epoch number encoded in ``checkpoint_epoch_N.pth`` (None for other names)."""
    match = CKPT_PATTERN.match(Path(path).name)
    return int(match.group(1)) if match else None


def list_checkpoints(ckpt_dir):
    """``checkpoint_epoch_N.pth`` files of ``ckpt_dir`` sorted by epoch (oldest first)."""
    ckpt_dir = Path(ckpt_dir)
    if not ckpt_dir.is_dir():
        return []
    found = [(checkpoint_epoch(p), p) for p in ckpt_dir.iterdir() if p.is_file()]
    return [p for epoch, p in sorted((e, p) for e, p in found if e is not None)]


def find_latest_checkpoint(ckpt_dir):
    """The checkpoint with the highest epoch in ``ckpt_dir`` that can be read, or None.

    Files that fail to load (for example cut off by a full disk) are skipped, newest first,
    with a warning naming them.
    """
    for path in reversed(list_checkpoints(ckpt_dir)):
        try:
            load_checkpoint(path)
        except RuntimeError as err:
            logging.getLogger(__name__).warning(f'skipping unreadable checkpoint: {err}')
            continue
        return path
    return None


def prune_checkpoints(ckpt_dir, max_num):
    """Delete the oldest checkpoints so that at most ``max_num`` remain; returns the deleted paths."""
    if max_num is None or max_num <= 0:
        return []
    ckpts = list_checkpoints(ckpt_dir)
    removed = ckpts[:max(len(ckpts) - max_num, 0)]
    for path in removed:
        path.unlink()
    return removed


def restore_training_state(filename, model, optimizer=None, scheduler=None, scaler=None, logger=None):
    """Resume: load weights (strict), optimizer, scheduler and scaler; returns ``(epoch, it)``.

    A checkpoint without scheduler state (e.g. from another tool) leaves the scheduler to be
    fast-forwarded by the caller; the returned ``it`` tells it how far.
    """
    state = load_checkpoint(filename)
    unwrap_model(model).load_state_dict(state['model_state'], strict=True)
    if optimizer is not None and state.get('optimizer_state') is not None:
        optimizer.load_state_dict(state['optimizer_state'])
    restored_scheduler = False
    if scheduler is not None and state.get('scheduler_state') is not None:
        scheduler.load_state_dict(state['scheduler_state'])
        restored_scheduler = True
    if scaler is not None and state.get('scaler_state') is not None:
        scaler.load_state_dict(state['scaler_state'])
    epoch, it = int(state.get('epoch') or 0), int(state.get('it') or 0)
    if scheduler is not None and not restored_scheduler:
        if logger is not None:
            logger.info(f'{filename} has no scheduler state: stepping the LR schedule {it} times')
        with warnings.catch_warnings():  # "step() before optimizer.step()" is intended here
            warnings.filterwarnings('ignore', message=re.escape('Detected call of `lr_scheduler.step()`'))
            for _ in range(it):
                scheduler.step()
    if logger is not None:
        logger.info(f'resumed from {filename}: epoch {epoch}, iteration {it}')
    return epoch, it


def export_weights(src, dst, dtype=torch.float16):
    """A small inference checkpoint from a training one: ``model_state`` only, floating-point
    tensors cast to ``dtype`` (loading casts them back to the model's dtype), plus ``epoch``,
    ``it``, ``version`` and ``exported_from``. Written atomically; returns ``dst``."""
    state = load_checkpoint(src)
    weights = {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in state['model_state'].items()}
    return save_checkpoint({'epoch': state.get('epoch'), 'it': state.get('it'), 'model_state': weights,
                            'optimizer_state': None, 'version': state.get('version'),
                            'exported_from': Path(src).name}, dst)
