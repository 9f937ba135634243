"""Stamps of generated data: a dataset refuses sequences that an older generator made.

A generator that writes KITTI-layout sequences also writes ``DATA_PATH/<folder>/SSSS.json``, one
stamp per sequence, last (so an interrupted write leaves none). :data:`STAMP_KINDS` maps each
such folder to the function that says what is wrong with one stamp (``problem(stamp dict,
label_file) -> None | str``, as ``'module:function'``, imported on first use). A dataset calls
:func:`check_stamps` when it is built, so every entry point (tools/train.py, tools/test.py, the
demo, ``build_dataloader``) refuses stale data. A folder with no stamp folder (real KITTI) is not
checked; in a stamped folder a labelled sequence without a stamp is stale too.

A new generator plugs in with one line: ``register_stamp_kind('my_sim',
'my_package.my_sim.stamp:stamp_problem')`` (or an entry in :data:`STAMP_KINDS`).
"""
import importlib
import json
from pathlib import Path

STAMP_KINDS = {'synthetic': 'pcdet_sot.datasets.synthetic.stamp:version_problem',
               'replay': 'pcdet_sot.datasets.synthetic.replay:replay_stamp_problem'}


class StaleDataError(RuntimeError):
    """Sequences under a DATA_PATH that the current generator does not make."""


def register_stamp_kind(folder, problem):
    """Check the stamps in ``DATA_PATH/<folder>/`` with ``problem`` (a callable or ``'module:function'``)."""
    if folder in STAMP_KINDS and STAMP_KINDS[folder] != problem:
        raise ValueError(f"stamp folder '{folder}' is already checked by {STAMP_KINDS[folder]}")
    STAMP_KINDS[folder] = problem


def _resolve(problem):
    if callable(problem):
        return problem
    module, _, name = problem.partition(':')
    return getattr(importlib.import_module(module), name)


def stale_stamped(data_path, sequences, label_file):
    """``{seq: reason}`` of the sequences (names like ``'0003'``) whose stamp is missing or stale;
    ``label_file(seq)``: the sequence's label file (a sequence without one is not checked)."""
    stale = {}
    for folder, problem in STAMP_KINDS.items():
        stamp_dir = Path(data_path) / folder
        if not stamp_dir.is_dir() or not any(stamp_dir.glob('*.json')):
            continue
        problem = _resolve(problem)
        for seq in sequences:
            path = stamp_dir / f'{seq}.json'
            if not path.is_file():
                if Path(label_file(seq)).is_file():
                    stale[seq] = (f'{label_file(seq)} has no stamp {path} (made by an older generator, '
                                  f'or its writing was interrupted)')
                continue
            try:
                stamp = json.loads(path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as err:
                raise StaleDataError(f'{path}: not a JSON stamp ({err})') from err
            why = problem(stamp, Path(label_file(seq))) if isinstance(stamp, dict) else 'not a JSON object'
            if why:
                stale[seq] = f'{path}: {why}'
    return stale


def check_stamps(data_path, sequences, label_file):
    """Raise :class:`StaleDataError` naming every stale sequence (see :func:`stale_stamped`)."""
    stale = stale_stamped(data_path, sequences, label_file)
    if stale:
        raise StaleDataError(f'{data_path} holds sequences the current generator does not make: '
                             + '; '.join(f'{seq}: {why}' for seq, why in sorted(stale.items()))
                             + '. Remake them (e.g. tools/make_synthetic.py --overwrite) or point DATA_PATH elsewhere.')
