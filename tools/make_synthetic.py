"""Write the built-in synthetic LiDAR tracking dataset in the KITTI tracking layout.

    python tools/make_synthetic.py --out data/synthetic_kitti --sequences 21 --frames 100 --seed 0

makes ``OUT/training/{velodyne,label_02,calib}`` with a progress bar and prints the labelled
tracklets and frames per class (and how many of them hold points).
"""
import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pcdet_sot.datasets.synthetic import generate_dataset  # noqa: E402
from tool_utils import run_main  # noqa: E402


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', required=True, help='dataset root (training/ is created inside)')
    parser.add_argument('--sequences', type=int, default=21, help='number of sequences (21: standard splits)')
    parser.add_argument('--frames', type=int, default=100, help='frames per sequence (10 Hz)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--overwrite', action='store_true', help='replace sequences already in --out')
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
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
