"""A whole KITTI tracking folder replayed (:mod:`.replay`): which files each sequence uses,
and the render of all of them, in parallel processes when asked."""
import logging
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from ..kitti.reader import label_frames
from .render_randomisation import render_for
from .replay import replay_lidar_spec, replay_stamp_path, write_replay_sequence

logger = logging.getLogger(__name__)


def replay_sources(kitti_dir, calib=None, sequences=None):
    """The input files of each sequence of a KITTI tracking folder.

    Args:
        kitti_dir: folder holding ``label_02/`` (and ``calib/``, optionally ``oxts/``).
        calib: one calibration file for every sequence that has none of its own.
        sequences: sequence numbers to take (default: every label file).
    Returns:
        list of dicts ``seq, label_file, calib_file, oxts_file (or None), shared_calib (bool)``.
    Raises:
        FileNotFoundError naming the missing label folder, label file or calibration.
    """
    kitti_dir = Path(kitti_dir)
    label_dir = kitti_dir / 'label_02'
    if not label_dir.is_dir():
        raise FileNotFoundError(f'{label_dir} not found: --kitti must be a KITTI tracking folder '
                                f'(e.g. data_tracking_label_2/training) holding label_02/')
    available = sorted(int(p.stem) for p in label_dir.glob('*.txt') if p.stem.isdigit())
    if sequences is None:
        sequences = available
    if not sequences:
        raise FileNotFoundError(f'{label_dir} holds no SSSS.txt label files')
    if calib is not None and not Path(calib).is_file():
        raise FileNotFoundError(f'--calib {calib}: no such file')
    sources = []
    for seq in sequences:
        label_file = label_dir / f'{seq:04d}.txt'
        if not label_file.is_file():
            raise FileNotFoundError(f'{label_file} not found (sequences with labels: '
                                    f'{", ".join(str(s) for s in available) or "none"})')
        own_calib = kitti_dir / 'calib' / f'{seq:04d}.txt'
        if own_calib.is_file():
            calib_file, shared = own_calib, False
        elif calib is not None:
            calib_file, shared = Path(calib), True
        else:
            raise FileNotFoundError(f'{own_calib} not found; pass --calib FILE to use one calibration '
                                    f'for every sequence without its own')
        oxts = kitti_dir / 'oxts' / f'{seq:04d}.txt'
        sources.append(dict(seq=seq, label_file=label_file, calib_file=calib_file,
                            oxts_file=oxts if oxts.is_file() else None, shared_calib=shared))
    return sources


def _render(out_dir, src, seed, on_frame=None, randomise=False, ego_poses='auto'):
    render = render_for(seed, src['seq'], randomise, replay_lidar_spec().elevations_deg.size)
    return write_replay_sequence(out_dir, src['label_file'], src['calib_file'], src['oxts_file'], src['seq'], seed,
                                 on_frame=on_frame, render=render, ego_poses=ego_poses)


def make_replay(kitti_dir, out_dir, calib=None, sequences=None, seed=0, overwrite=False, progress=False, jobs=1,
                randomise=False, ego_poses='auto'):
    """Replay ``kitti_dir`` into ``out_dir`` (see :func:`replay_sources` for the arguments);
    ``randomise``: every sequence draws its own render (:mod:`.render_randomisation`).

    Says once (log, warning level) which sequences have no poses and which use the shared
    calibration. ``jobs`` > 1 renders sequences in that many processes. ``ego_poses``: ``'auto'``
    (oxts where present, else none), ``'labels'`` (estimated from the labels, see
    :mod:`.ego_from_labels`; a sequence where that fails is logged and rendered without) or
    ``'none'``.

    Returns:
        ``{'sequences': n, 'frames': n, 'points_per_frame': mean, 'no_poses': [seq, ...],
        'poses': {seq: 'oxts' | 'labels' | 'none'}}``.
    """
    sources = replay_sources(kitti_dir, calib, sequences)
    out_dir = Path(out_dir)
    if not overwrite:
        for src in sources:
            if (out_dir / 'training' / 'label_02' / f'{src["seq"]:04d}.txt').exists() or \
                    replay_stamp_path(out_dir, src['seq']).exists():
                raise FileExistsError(f'sequence {src["seq"]:04d} already in {out_dir}; pass overwrite '
                                      f'(--overwrite) to replace it')
    shared = [s['seq'] for s in sources if s['shared_calib']]
    if shared:
        logger.warning(f'calibration {calib} used for the sequences without their own: '
                       f'{", ".join(f"{s:04d}" for s in shared)}')
    no_poses = [s['seq'] for s in sources if s['oxts_file'] is None]
    if ego_poses != 'auto':
        logger.info(f'ego poses {ego_poses!r} asked: oxts/SSSS.txt files are not used')
    elif no_poses:
        logger.warning(f'no oxts/SSSS.txt (GPS/IMU poses) in {kitti_dir} for '
                       f'{", ".join(f"{s:04d}" for s in no_poses)}: the scenery there is fixed relative to '
                       f'the sensor (the ego\'s own motion is not rendered)')
    bar = None
    if progress:
        from tqdm import tqdm
        total = sum(max(label_frames(src['label_file']), default=-1) + 1 for src in sources)
        bar = tqdm(total=total, unit='frame', desc='KITTI replay')
    results = []
    try:
        if jobs <= 1:
            for src in sources:
                results.append(_render(out_dir, src, seed, bar.update if bar is not None else None, randomise,
                                       ego_poses=ego_poses))
        else:
            with ProcessPoolExecutor(max_workers=min(jobs, len(sources), os.cpu_count() or 1)) as pool:
                futures = [pool.submit(_render, out_dir, src, seed, None, randomise, ego_poses=ego_poses)
                           for src in sources]
                for fut in as_completed(futures):
                    results.append(fut.result())
                    if bar is not None:
                        bar.update(results[-1]['frames'])
    finally:
        if bar is not None:
            bar.close()
    points = [c for r in results for c in r['points']]
    used = {r['seq']: r['poses'] for r in results}
    return {'sequences': len(results), 'frames': len(points),
            'points_per_frame': float(sum(points) / max(len(points), 1)),
            'no_poses': [s['seq'] for s in sources if used.get(s['seq']) == 'none'],
            'poses': {s['seq']: used[s['seq']] for s in sources if s['seq'] in used}}
