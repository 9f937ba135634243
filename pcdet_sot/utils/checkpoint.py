"""Training checkpoints: OpenPCDet's file layout, written atomically, read without running code.

A checkpoint is ``<ckpt_dir>/checkpoint_epoch_N.pth`` holding a dict of plain types only
(tensors, dicts, lists, str, int, float, None):

==================== ================================================================
key                  value
==================== ================================================================
epoch, it            epochs and iterations trained (the resume position: an epoch end)
model_state          ``{name: tensor}`` of the model (CPU)
optimizer_state      ``optimizer.state_dict()`` (None in exported weights)
scheduler_state      ``lr_scheduler.state_dict()``
scaler_state         the AMP GradScaler's state (None without fp16 AMP)
rng_state            list by rank of :func:`pcdet_sot.utils.rng_state.capture_rng_state` (training)
model_identity       :func:`model_identity` of the config it was trained with
version              ``pcdet_sot+<version>``
digest               :func:`state_digest` of every other entry (sha256), written on save
==================== ================================================================

Guarantees:

* loading never runs code: ``torch.load(weights_only=True)``; a file whose pickle needs
  anything else raises :class:`CheckpointError` ("not a plain checkpoint");
* a damaged file is detected: the digest is checked on every load (a file written before
  digests existed loads with a warning);
* a crash mid-write never leaves a truncated file under the final name (temporary file in the
  same folder + ``os.replace``; a leftover temporary file is removed by
  :func:`remove_stale_temp_files` on the next start);
* a checkpoint knows what it is: :func:`check_identity` warns when the class or the MODEL
  section it was trained with differ from the config in use (a warning, not a refusal: evaluating a
  model on another class is a legitimate experiment).
"""
import hashlib
import json
import logging
import os
import re
import tempfile
import warnings
from pathlib import Path

import torch

from ..version import __version__

CKPT_PATTERN = re.compile(r'^checkpoint_epoch_(\d+)\.pth$')
TEMP_PATTERN = re.compile(r'^\.checkpoint_epoch_\d+\.pth\..+\.tmp$')  # what save_checkpoint's mkstemp makes
IDENTITY_FIELDS = ('cfg_name', 'category', 'model_hash', 'input_hash')
FIELD_NAMES = {'category': 'class', 'model_hash': 'MODEL section',
               'input_hash': 'network input (DATA_CONFIG search frame and grid)'}
_log = logging.getLogger(__name__)  # tools' loggers ('pcdet_sot') show its warnings


class CheckpointError(RuntimeError):
    """A checkpoint file that cannot be used: unreadable, not plain, damaged or not a checkpoint."""


def model_state_to_cpu(model_state):
    return {k: v.detach().cpu() for k, v in model_state.items()}


def unwrap_model(model):
    """The module inside DistributedDataParallel / DataParallel (the model itself otherwise)."""
    return model.module if isinstance(model, (torch.nn.parallel.DistributedDataParallel,
                                              torch.nn.DataParallel)) else model


def _digest(obj):
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def model_identity(cfg):
    """``{'cfg_name', 'category', 'model_hash', 'input_hash'}`` of a full config: its ``TAG`` (file
    stem), ``DATA_CONFIG.CATEGORY``, the sha256 of its MODEL section as sorted JSON, and that of
    what the network's input means: the search frame (``POINT_CLOUD_RANGE``, ``SEARCH_FRAME_Z``)
    and the pillar grid (a network trained on LiDAR heights reads relative ones as garbage)."""
    data = cfg.DATA_CONFIG
    processor = data.get('DATA_PROCESSOR', {})
    network_input = dict(POINT_CLOUD_RANGE=data.get('POINT_CLOUD_RANGE'),
                         SEARCH_FRAME_Z=data.get('SEARCH_FRAME_Z', 'absolute'),
                         NUM_POINT_FEATURES=data.get('NUM_POINT_FEATURES'), VOXEL_SIZE=processor.get('VOXEL_SIZE'),
                         MAX_POINTS_PER_VOXEL=processor.get('MAX_POINTS_PER_VOXEL'))
    return {'cfg_name': cfg.get('TAG'), 'category': data.get('CATEGORY'), 'model_hash': _digest(cfg.MODEL),
            'input_hash': _digest(network_input)}


def checkpoint_state(model=None, optimizer=None, epoch=None, it=None, scheduler=None, scaler=None,
                     identity=None, rng_state=None):
    """The dict :func:`save_checkpoint` writes; weights are moved to CPU."""
    return {
        'epoch': epoch,
        'it': it,
        'model_state': model_state_to_cpu(unwrap_model(model).state_dict()) if model is not None else None,
        'optimizer_state': optimizer.state_dict() if optimizer is not None else None,
        'scheduler_state': scheduler.state_dict() if scheduler is not None else None,
        'scaler_state': scaler.state_dict() if scaler is not None else None,
        'rng_state': rng_state,
        'model_identity': dict(identity) if identity is not None else None,
        'version': f'pcdet_sot+{__version__}',
    }


def _feed(hasher, obj):
    if torch.is_tensor(obj):
        t = obj.detach().cpu().contiguous()
        hasher.update(f'T{t.dtype}{tuple(t.shape)}'.encode())
        hasher.update(t.reshape(-1).view(torch.uint8).numpy())  # raw bytes: bfloat16 has no numpy dtype
    elif isinstance(obj, dict):
        hasher.update(b'D%d' % len(obj))
        for key, val in obj.items():
            _feed(hasher, key)
            _feed(hasher, val)
    elif isinstance(obj, (list, tuple)):
        hasher.update(b'L%d' % len(obj))
        for val in obj:
            _feed(hasher, val)
    else:
        hasher.update(f'{type(obj).__name__}:{obj!r};'.encode())


def state_digest(state):
    """sha256 (hex) over every entry of ``state`` but ``digest``, in order: tensors by dtype, shape
    and bytes, other values by type and repr."""
    hasher = hashlib.sha256()
    _feed(hasher, {k: v for k, v in state.items() if k != 'digest'})
    return hasher.hexdigest()


def _current_umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_checkpoint(state, filename):
    """Write ``state`` plus its ``digest`` to ``filename`` atomically (temp file in the same folder +
    ``os.replace``)."""
    filename = Path(filename)
    filename.parent.mkdir(parents=True, exist_ok=True)
    state = dict(state, digest=state_digest(state))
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


def _weights_only_refusal(filename, err):
    """The error for a file torch's weights-only unpickler stopped at (None for other errors)."""
    text = str(err)
    if 'Weights only load failed' not in text:
        return None
    unsafe = re.search(r'GLOBAL ([\w.]+)', text)
    if unsafe:
        return CheckpointError(
            f"{filename} is not a plain checkpoint: its pickle needs {unsafe.group(1)}, and pcdet_sot loads "
            f"only tensors, dicts, lists, strings and numbers (weights_only=True), so that opening a file "
            f"never runs code from it")
    detail = re.search(r'(Unsupported[^\n]*)', text)
    return CheckpointError(f"cannot read checkpoint {filename}: not a pickle of plain types (the weights-only "
                           f"reader stopped at: {detail.group(1) if detail else 'an unknown record'})")


CHECKPOINT_MAGIC = (b'PK\x03\x04', b'\x80')   # torch.save's zip archive; the legacy format's first pickle


def _not_a_checkpoint(filename):
    """Why ``filename`` cannot be a torch checkpoint from its first bytes (None when it may be one)."""
    with open(filename, 'rb') as f:
        head = f.read(80)
    if not head:
        return 'the file is empty (0 bytes)'
    if head.startswith(CHECKPOINT_MAGIC):
        return None
    what = "it is neither the zip archive torch.save writes nor a pickle"
    text = head.decode('utf-8', errors='replace')[:len(head) - 3 if len(head) == 80 else None]  # a cut character
    if text.strip() and all(c.isprintable() or c in '\n\r\t' for c in text):
        return (f"{what}: it is a text file (it begins {text.strip().splitlines()[0][:60]!r}), e.g. a config or a "
                f"log given as --ckpt")
    return f"{what}: it begins with the bytes {head[:8].hex(' ')}"


def load_checkpoint(filename, map_location='cpu'):
    """Read a checkpoint dict without running code, and check its digest.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: naming the file: it cannot be read, its pickle needs more than plain
            types, it is no pcdet_sot checkpoint, or its digest does not match (damaged).
    """
    filename = Path(filename)
    if not filename.is_file():
        raise FileNotFoundError(f"checkpoint not found: {filename}")
    reason = _not_a_checkpoint(filename)
    if reason is not None:
        raise CheckpointError(f"cannot read checkpoint {filename}: not a PyTorch checkpoint, {reason}")
    try:
        state = torch.load(filename, map_location=map_location, weights_only=True)
    except Exception as err:  # torch.load raises KeyError, IndexError, EOFError, ... on garbage
        refusal = _weights_only_refusal(filename, err)
        if refusal is not None:
            raise refusal from None
        raise CheckpointError(f"cannot read checkpoint {filename}: {type(err).__name__}: {err}") from err
    if not isinstance(state, dict) or 'model_state' not in state:
        raise CheckpointError(f"{filename} is not a pcdet_sot checkpoint (no 'model_state' key)")
    if 'digest' not in state:
        _log.warning(f'{filename} has no digest (written by an older pcdet_sot): damage to it cannot be '
                       f'detected; re-save it with tools/export_weights.py')
    elif state_digest(state) != state['digest']:
        raise CheckpointError(f"{filename} is damaged: its contents do not match the sha256 digest stored "
                              f"when it was written; restore the file from a copy or train again")
    return state


def check_identity(state, identity, filename):
    """Warn (logger ``pcdet_sot.utils.checkpoint``) when the checkpoint's ``model_identity``
    differs from ``identity`` (the config in use) in class, MODEL hash or input hash; returns the
    differing fields (a differing config name alone is only logged at INFO level)."""
    stored = state.get('model_identity')
    if identity is None:
        return []
    if not stored:
        _log.warning(f'{filename} does not record which config it was trained with (written by an older '
                       f'pcdet_sot): cannot check it matches {identity.get("cfg_name")}')
        return []
    # checkpoints of older versions record no input_hash: that field is checked only where recorded
    differing = [k for k in IDENTITY_FIELDS if identity.get(k) is not None and stored.get(k) != identity[k]
                 and (k != 'input_hash' or stored.get(k) is not None)]
    if not differing:
        return []
    text = (f"{filename} was trained with config '{stored.get('cfg_name')}' (class {stored.get('category')}, "
            f"MODEL hash {stored.get('model_hash')}, input hash {stored.get('input_hash')}); the config in use "
            f"is '{identity.get('cfg_name')}' (class {identity.get('category')}, MODEL hash "
            f"{identity.get('model_hash')}, input hash {identity.get('input_hash')})")
    if differing == ['cfg_name']:
        _log.info(text)
        return []
    serious = [k for k in differing if k != 'cfg_name']
    what = ' and '.join(FIELD_NAMES[k] for k in serious)
    _log.warning(f'CHECKPOINT MISMATCH: {text}: different {what}; the results are those of this checkpoint, '
                 f'not of a model trained for this config')
    return serious


def state_dict_report(own, state_dict):
    """``{'missing', 'unexpected', 'shape_mismatch'}`` name lists of ``state_dict`` against the
    model's own ``own`` state dict."""
    return {
        'missing': sorted(k for k in own if k not in state_dict),
        'unexpected': sorted(k for k in state_dict if k not in own),
        'shape_mismatch': sorted(f'{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}'
                                 for k in state_dict if k in own and own[k].shape != state_dict[k].shape),
    }


def summarise_report(report, num_model_tensors, first=3):
    """One short line per non-empty kind of :func:`state_dict_report` (counts, the first names)."""
    lines = []
    for kind in ('missing', 'unexpected', 'shape_mismatch'):
        names = report[kind]
        if names:
            more = f' (+{len(names) - first} more)' if len(names) > first else ''
            lines.append(f"{len(names)} {kind} keys: {', '.join(names[:first])}{more}")
    return f'of {num_model_tensors} model tensors: ' + '; '.join(lines)


def mismatch_error(filename, report, num_model_tensors, state, identity=None):
    """The error for a strict load that does not match: the counts, the first names, the likely cause."""
    stored = state.get('model_identity') or {}
    if identity is not None and stored.get('model_hash') and stored['model_hash'] != identity['model_hash']:
        cause = (f"it was trained with config '{stored.get('cfg_name')}', whose MODEL section differs from "
                 f"the one of '{identity.get('cfg_name')}' in use")
    else:
        cause = 'it was made for another MODEL config (e.g. SMAT vs PillarTrack, or another model size)'
    return CheckpointError(f'{filename} does not match the model, {summarise_report(report, num_model_tensors)}. '
                           f'Likely cause: {cause}.')


def load_model_state(model, state, filename, identity=None):
    """Load ``state['model_state']`` into ``model`` strictly, with a short error when it does not match."""
    model = unwrap_model(model)
    own = model.state_dict()
    report = state_dict_report(own, state['model_state'])
    if any(report.values()):
        raise mismatch_error(filename, report, len(own), state, identity)
    model.load_state_dict(state['model_state'], strict=True)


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
    """The checkpoint with the highest epoch in ``ckpt_dir`` that can be used, or None.

    Files that fail to load (cut off by a full disk, damaged, a text file under a checkpoint's
    name) are skipped, newest first, with a warning naming them.
    """
    for path in reversed(list_checkpoints(ckpt_dir)):
        try:
            load_checkpoint(path)
        except CheckpointError as err:
            _log.warning(f'skipping unusable checkpoint: {err}')
            continue
        return path
    return None


def remove_stale_temp_files(ckpt_dir):
    """Delete the temporary files of checkpoint writes that were killed midway; returns them.

    Call only while holding the run's lock (:mod:`pcdet_sot.train_utils.run_lock`), so that no
    live writer's file is removed.
    """
    ckpt_dir = Path(ckpt_dir)
    stale = sorted(p for p in ckpt_dir.iterdir() if TEMP_PATTERN.match(p.name)) if ckpt_dir.is_dir() else []
    for path in stale:
        _log.warning(f'removing {path}: the temporary file of a checkpoint write that did not finish')
        path.unlink()
    return stale


def prune_checkpoints(ckpt_dir, max_num):
    """Delete the oldest checkpoints so that at most ``max_num`` remain; returns the deleted paths."""
    if max_num is None or max_num <= 0:
        return []
    ckpts = list_checkpoints(ckpt_dir)
    removed = ckpts[:max(len(ckpts) - max_num, 0)]
    for path in removed:
        path.unlink()
    return removed


def restore_training_state(filename, model, optimizer=None, scheduler=None, scaler=None, logger=None,
                           identity=None):
    """Resume: load weights (strict), optimizer, scheduler and scaler; returns ``(epoch, it,
    rng_state)`` (``rng_state``: for :func:`pcdet_sot.utils.rng_state.restore_rng_state`, None when
    the checkpoint has none).

    A checkpoint without scheduler state (e.g. from another tool) leaves the scheduler to be
    fast-forwarded by the caller; the returned ``it`` tells it how far.
    """
    state = load_checkpoint(filename)
    check_identity(state, identity, filename)
    load_model_state(model, state, filename, identity)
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
    return epoch, it, state.get('rng_state')


def export_weights(src, dst, dtype=torch.float16, identity=None):
    """A small inference checkpoint from a training one: ``model_state`` only, floating-point
    tensors cast to ``dtype`` (loading casts them back to the model's dtype), plus ``epoch``,
    ``it``, ``version``, ``exported_from`` (the training checkpoint's name) and ``model_identity``
    (``identity``, else the source's). Written atomically with a digest; returns ``dst``."""
    state = load_checkpoint(src)
    identity = identity or state.get('model_identity')
    if not identity:
        raise CheckpointError(f'{src} does not record which config it was trained with: pass the config '
                              f'(tools/export_weights.py --cfg_file) so that the exported file does')
    weights = {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in state['model_state'].items()}
    return save_checkpoint({'epoch': state.get('epoch'), 'it': state.get('it'), 'model_state': weights,
                            'optimizer_state': None, 'model_identity': dict(identity),
                            'version': state.get('version'),
                            'exported_from': state.get('exported_from') or Path(src).name}, dst)
