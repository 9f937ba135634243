"""Per-sequence stamps: which generator version, seed, length and sensor made a sequence.

A generated sequence ``SSSS`` gets ``training/synthetic/SSSS.json``, written after its scans
and labels, so an interrupted write leaves no stamp. Anything that needs "the data the current
generator makes" (the demo, the numbers in docs/benchmarks.md) checks the stamps instead of
trusting that a folder with ``label_02/`` in it is current; every dataset built on the folder
refuses sequences of another generator version (:mod:`pcdet_sot.datasets.data_stamps`).
"""
import dataclasses
import json
from pathlib import Path

import numpy as np

from .sensor import LidarSpec

# Bump whenever a change alters what a (seed, sequence, frames) triple produces. Version 1 is
# the unstamped generator of the first session, whose worlds differ from today's.
GENERATOR_VERSION = 2
# what a randomised render adds to a stamp (render_randomisation.py); a plain render has neither key
RENDER_KEYS = ('render_randomised', 'render_params')


def sequence_paths(root, seq):
    """``(velodyne folder, label file, calib file)`` of sequence ``seq`` under ``root``."""
    train = Path(root) / 'training'
    return train / 'velodyne' / f'{seq:04d}', train / 'label_02' / f'{seq:04d}.txt', train / 'calib' / f'{seq:04d}.txt'


def stamp_path(root, seq):
    return Path(root) / 'training' / 'synthetic' / f'{seq:04d}.json'


def stamp_contents(seed, num_frames, lidar_spec, render=None):
    """A stamp's dict; ``render`` (a randomised render's RenderParams, or None for the plain
    render) adds ``RENDER_KEYS``: the flag and the drawn parameters, as JSON reads them back."""
    spec = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
            for k, v in dataclasses.asdict(lidar_spec).items()}
    stamp = {'generator_version': GENERATOR_VERSION, 'seed': int(seed), 'num_frames': int(num_frames),
             'lidar_spec': spec}
    if render is not None:
        stamp.update(zip(RENDER_KEYS, (True, json.loads(json.dumps(dataclasses.asdict(render))))))
    return stamp


def read_stamp(path):
    """The dict of a stamp file; a file that is not JSON is an error naming it."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f'{path}: not a JSON stamp ({err})') from err


def write_stamp(root, seq, seed, num_frames, lidar_spec):
    path = stamp_path(root, seq)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix('.json.tmp')
    tmp.write_text(json.dumps(stamp_contents(seed, num_frames, lidar_spec), indent=1))
    tmp.replace(path)


def version_problem(stamp, label_file=None):
    """What is wrong with a stamp for a dataset reading it (the seed and length are the user's
    choice, the generator version is not): None when it is current
    (:data:`pcdet_sot.datasets.data_stamps.STAMP_KINDS`)."""
    have = stamp.get('generator_version')
    if have != GENERATOR_VERSION:
        return f'generator_version {have!r}, the current generator is version {GENERATOR_VERSION}'
    return None


def stale_sequences(root, sequences, num_frames=100, seed=0, lidar_spec=None):
    """Sequences under ``root`` that are not what the current generator makes.

    Returns:
        ``{seq: reason}``; ``reason`` is ``'absent'`` when the sequence has no label file
        (nothing to lose by writing it), otherwise a sentence saying what differs.
    """
    want = stamp_contents(seed, num_frames, lidar_spec if lidar_spec is not None else LidarSpec())
    stale = {}
    for seq in sequences:
        path = stamp_path(root, seq)
        if not path.is_file():
            label_file = sequence_paths(root, seq)[1]
            stale[seq] = ('absent' if not label_file.exists() else
                          f'{label_file} has no stamp {path} (made before generator '
                          f'version {GENERATOR_VERSION}, or its writing was interrupted)')
            continue
        have = read_stamp(path)
        diff = [f'{key} {have.get(key)!r} (wanted {want[key]!r})' for key in want if have.get(key) != want[key]]
        if diff:
            stale[seq] = f'{path}: ' + ', '.join(d if not d.startswith('lidar_spec') else 'another lidar_spec'
                                                 for d in diff)
    return stale
