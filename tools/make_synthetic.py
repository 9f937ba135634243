"""Write the built-in synthetic LiDAR tracking dataset in the KITTI tracking layout.

    python tools/make_synthetic.py --out data/synthetic_kitti --sequences 21 --frames 100 --seed 0
    python tools/make_synthetic.py --out data/synthetic_kitti \
        --cfg_file cfgs/synthetic_models/pillartrack_small_car.yaml --modes train

The first form makes ``OUT/training/{velodyne,label_02,calib}`` (sequences 0 .. N-1) with a
progress bar and prints the labelled tracklets and frames per class (and how many of them hold
points). The second makes only the sequences of the config's splits for ``--modes`` (train:
what tools/train.py reads, test: what tools/test.py reads) that are absent, seed 0, as
tools/demo.py does.
"""
import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pcdet_sot.config import cfg_from_yaml_file  # noqa: E402
from pcdet_sot.datasets.synthetic import generate_dataset, generate_sequences, stale_sequences  # noqa: E402
from pcdet_sot.utils.common_utils import create_logger  # noqa: E402
from tool_utils import run_main  # noqa: E402


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', required=True, help='dataset root (training/ is created inside)')
    parser.add_argument('--sequences', type=int, default=21, help='number of sequences (21: standard splits)')
    parser.add_argument('--frames', type=int, default=100, help='frames per sequence (10 Hz)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--overwrite', action='store_true', help='replace sequences already in --out')
    parser.add_argument('--cfg_file', default=None, help='make only the absent sequences of this config\'s splits')
    parser.add_argument('--modes', nargs='+', choices=('train', 'test'), default=['train'],
                        help='with --cfg_file: the splits (DATA_SPLIT) to make')
    return parser.parse_args(argv)


def split_sequences(cfg_file, mode):
    """Sequence numbers of the split a config reads in ``mode`` ('train' or 'test')."""
    data_cfg = cfg_from_yaml_file(cfg_file).DATA_CONFIG
    return [int(s) for s in data_cfg.SPLITS[data_cfg.DATA_SPLIT[mode]]]


def ensure_sequences(data_path, sequences, num_frames, logger, seed=0):
    """Make the synthetic ``sequences`` that are absent under ``data_path``; refuse ones made
    otherwise: a folder made by another generator version, seed or length is an error rather
    than data read as if it were current."""
    stale = stale_sequences(data_path, sorted(sequences), num_frames, seed=seed)
    foreign = {seq: why for seq, why in stale.items() if why != 'absent'}
    if foreign:
        raise RuntimeError(f'{data_path} holds synthetic sequences the current generator does not make: '
                           + '; '.join(f'{seq:04d}: {why}' for seq, why in sorted(foreign.items()))
                           + f'. Remove {data_path} (it is remade as needed) or use another folder.')
    absent = sorted(stale)
    if not absent:
        logger.info(f'synthetic dataset found: {data_path / "training"} (sequences {sorted(sequences)})')
        return
    logger.info(f'making synthetic KITTI-format sequences {absent} in {data_path} ...')
    t0 = time.time()
    generate_sequences(data_path, absent, num_frames=num_frames, seed=seed, progress=True)
    logger.info(f'{len(absent)} sequences ready in {time.time() - t0:.0f} s')


def main(argv=None):
    args = parse_args(argv)
    if args.cfg_file:
        sequences = sorted({s for mode in args.modes for s in split_sequences(args.cfg_file, mode)})
        ensure_sequences(Path(args.out).resolve(), sequences, args.frames, create_logger(), seed=args.seed)
        return {'sequences': sequences}
    t0 = time.time()
    summary = generate_dataset(args.out, args.sequences, args.frames, args.seed,
                               overwrite=args.overwrite, progress=True)
    elapsed = time.time() - t0
    print(f"{summary['frames']} frames in {elapsed:.1f} s ({summary['frames'] / elapsed:.1f} frames/s), "
          f"{summary['points_per_frame']:.0f} points per frame on average")
    print(f"{'class':<11}{'tracklets':>10}{'frames':>9}{'tracklets w/ pts':>18}{'frames w/ pts':>15}")
    for name in ('Car', 'Van', 'Pedestrian', 'Cyclist'):
        c = summary['classes'].get(name, dict.fromkeys(
            ('tracklets', 'frames', 'tracklets_with_points', 'frames_with_points'), 0))
        print(f"{name:<11}{c['tracklets']:>10}{c['frames']:>9}{c['tracklets_with_points']:>18}"
              f"{c['frames_with_points']:>15}")
    return summary


if __name__ == '__main__':
    run_main(main)
