"""Every random stream a training draws from, as plain types for a checkpoint (exact resume).

A training draws from: python ``random``, numpy's global generator, torch's CPU (and CUDA)
generator (model init, dropout, the shuffle when the DataLoader has no generator), the
DataLoader's ``generator`` (the shuffle order and the workers' base seed, drawn anew each
epoch) and the dataset's own ``rng`` (``np.random.Generator``: pair draws and augmentation
when it runs in the main process; DataLoader workers re-seed their copy from the base seed).
Captured at an epoch end and restored before the next epoch, the resumed epochs draw exactly
what an uninterrupted run draws. ``DistributedSampler`` shuffles from its seed and
``set_epoch`` alone, so it needs no state.

The captured dict (numpy arrays become ``{'ndarray': list, 'dtype': str}``)::

    python            {'version', 'state' (list of int), 'gauss'}
    numpy             np.random.get_state(legacy=False)
    torch             uint8 tensor          cuda   list of uint8 tensors ([] without CUDA)
    loader_generator  uint8 tensor or None  dataset  the dataset rng's bit_generator.state or None
"""
import random

import numpy as np
import torch


def _plain(obj):
    if isinstance(obj, np.ndarray):
        return {'ndarray': obj.tolist(), 'dtype': str(obj.dtype)}
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _numpy(obj):
    if isinstance(obj, dict):
        if set(obj) == {'ndarray', 'dtype'}:
            return np.asarray(obj['ndarray'], dtype=obj['dtype'])
        return {k: _numpy(v) for k, v in obj.items()}
    return obj


def _dataset_rng(loader):
    rng = getattr(getattr(loader, 'dataset', None), 'rng', None)
    return rng if isinstance(rng, np.random.Generator) else None


def capture_rng_state(loader=None):
    """The random streams of this process and of ``loader`` (a DataLoader), as plain types."""
    version, state, gauss = random.getstate()
    generator = getattr(loader, 'generator', None)
    dataset_rng = _dataset_rng(loader)
    return {
        'python': {'version': version, 'state': list(state), 'gauss': gauss},
        'numpy': _plain(np.random.get_state(legacy=False)),
        'torch': torch.get_rng_state(),
        'cuda': torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        'loader_generator': generator.get_state() if generator is not None else None,
        'dataset': _plain(dataset_rng.bit_generator.state) if dataset_rng is not None else None,
    }


def restore_rng_state(state, loader=None):
    """Set the streams :func:`capture_rng_state` captured (a missing part raises, naming it)."""
    py = state['python']
    random.setstate((py['version'], tuple(py['state']), py['gauss']))
    np.random.set_state(_numpy(state['numpy']))
    torch.set_rng_state(state['torch'])
    if state['cuda'] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state['cuda'])
    generator = getattr(loader, 'generator', None)
    if (generator is None) != (state['loader_generator'] is None):
        raise ValueError(f"the checkpoint's RNG state {'has' if generator is None else 'lacks'} a DataLoader "
                         f"generator and this run's DataLoader {'lacks' if generator is None else 'has'} one: "
                         f"resume with the same --fix_random_seed setting as the run that wrote it")
    if generator is not None:
        generator.set_state(state['loader_generator'])
    dataset_rng = _dataset_rng(loader)
    if dataset_rng is not None and state['dataset'] is not None:
        dataset_rng.bit_generator.state = _numpy(state['dataset'])


def resume_rng_state(states, loader, rank, world_size, logger):
    """Restore this rank's entry of a checkpoint's ``rng_state`` list (see train_model); warn
    that the resume is not exact when there is none for this process layout."""
    if not states:
        logger.warning('the checkpoint holds no RNG state (written by an older pcdet_sot): the resumed '
                       'epochs draw other pairs and augmentations than an uninterrupted run would')
        return False
    if len(states) != world_size:
        logger.warning(f'the checkpoint holds the RNG states of {len(states)} processes and this run has '
                       f'{world_size}: resuming with fresh streams, not exactly')
        return False
    restore_rng_state(states[rank], loader)
    return True
