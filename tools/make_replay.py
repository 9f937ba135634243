"""Replay a KITTI tracking folder with the built-in LiDAR: real labels, rendered scans.

    python tools/make_replay.py --kitti ../shared/data/kitti_tracking/training \\
        --calib ../shared/data/kitti_tracking/training/calib/0000.txt --out data/kitti_replay --jobs 2

reads ``KITTI/label_02/SSSS.txt`` (and ``calib/SSSS.txt``, ``oxts/SSSS.txt`` where present) and
writes ``OUT/training/{velodyne,label_02,calib,oxts,replay}`` (see
pcdet_sot/datasets/synthetic/replay.py), which ``cfgs/dataset_configs/kitti_replay_*.yaml`` read.
A sequence without its own calibration is an error unless ``--calib`` names one for all of them.
``--ego_poses labels`` estimates each sequence's ego motion from its labels' static objects
(pcdet_sot/datasets/synthetic/ego_from_labels.py) so that the scenery stands still in the world
without oxts; a sequence with too few of them is logged and rendered with the scenery fixed to the
sensor. The choice is recorded in the stamp; the default (auto) renders as before.
``--randomise_render`` draws each sequence's own range noise, beam and return dropout,
intensity model and scenery mix from its seed (pcdet_sot/datasets/synthetic/render_randomisation.py,
which states the ranges) and records them in its stamp; without it the plain render is made.
"""
import argparse
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pcdet_sot.datasets.synthetic.replay_folder import make_replay  # noqa: E402
from tool_utils import run_main  # noqa: E402


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--kitti', required=True, help='KITTI tracking folder holding label_02/ (calib/, oxts/)')
    parser.add_argument('--out', required=True, help='dataset root (training/ is created inside)')
    parser.add_argument('--calib', default=None, help='calibration for every sequence without calib/SSSS.txt')
    parser.add_argument('--sequences', type=int, nargs='+', default=None, help='default: every label file')
    parser.add_argument('--seed', type=int, default=0, help='scenery, paint and sensor noise')
    parser.add_argument('--jobs', type=int, default=1, help='sequences rendered in parallel processes')
    parser.add_argument('--overwrite', action='store_true', help='replace sequences already in --out')
    parser.add_argument('--ego_poses', choices=('auto', 'labels', 'none'), default='auto',
                        help='sensor poses: auto = oxts/SSSS.txt where present, else none (scenery fixed '
                             'to the sensor); labels = estimated from the static objects of the label '
                             'file (too few: logged, none); none = never. Recorded in the stamp '
                             '(default: auto)')
    parser.add_argument('--randomise_render', action='store_true',
                        help='draw from --seed, per sequence: range noise, return dropout, dead beams '
                             '(and per frame: beams flickering out), intensity gain/falloff/noise, '
                             'ground reflectivity, '
                             'scenery density, spacing and mix (ranges: synthetic/render_randomisation.py), '
                             'recorded in the stamp; default off: the plain render')
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format='%(levelname)s %(message)s')
    t0 = time.time()
    summary = make_replay(args.kitti, args.out, calib=args.calib, sequences=args.sequences, seed=args.seed,
                          overwrite=args.overwrite, progress=True, jobs=args.jobs, randomise=args.randomise_render,
                          ego_poses=args.ego_poses)
    elapsed = time.time() - t0
    print(f"{summary['sequences']} sequences, {summary['frames']} frames in {elapsed:.1f} s "
          f"({summary['frames'] / elapsed:.1f} frames/s with {args.jobs} job(s)), "
          f"{summary['points_per_frame']:.0f} points per frame on average")
    return summary


if __name__ == '__main__':
    run_main(main)
