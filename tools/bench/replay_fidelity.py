"""Sim-vs-real: every real scan of a KITTI tracking folder against its replayed twin.

    python tools/bench/replay_fidelity.py --kitti ../shared/data/kitti_tracking/training [--write]

For each ``velodyne/SSSS/FFFFFF.bin`` present, the same frame is rendered by the KITTI replay
(pcdet_sot/datasets/synthetic/replay.py, the sensor and seed that tools/make_replay.py uses)
and both scans are measured alike (pcdet_sot/datasets/synthetic/fidelity.py): points inside
each labelled box, points per range ring, ground height under each box. Goal: every labelled
object within 0.5-2x of its real point count. Prints the
``## KITTI replay fidelity (tools/bench/replay_fidelity.py)`` section, and writes it into
docs/benchmarks.md with ``--write``.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

from pcdet_sot.datasets.kitti.reader import read_velodyne  # noqa: E402
from pcdet_sot.datasets.synthetic.fidelity import POINT_RATIO_GOAL, compare_frame, within_goal  # noqa: E402
from pcdet_sot.datasets.synthetic.replay import ReplaySequence, replay_lidar_spec  # noqa: E402
from pcdet_sot.datasets.synthetic.replay_folder import replay_sources  # noqa: E402
from pcdet_sot.datasets.synthetic.sensor import Lidar  # noqa: E402
from bench_report import add_write_flag, footer, publish  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## KITTI replay fidelity (tools/bench/replay_fidelity.py)'


def real_scans(kitti_dir):
    """``[(seq, frame, path)]`` of every real scan in ``kitti_dir/velodyne``."""
    out = []
    for path in sorted(Path(kitti_dir).glob('velodyne/[0-9]*/[0-9]*.bin')):
        out.append((int(path.parent.name), int(path.stem), path))
    return out


def measure(kitti_dir, calib=None, seed=0):
    """``[(seq, frame, compare_frame result)]`` for every real scan of ``kitti_dir``."""
    scans = real_scans(kitti_dir)
    if not scans:
        raise FileNotFoundError(f'{kitti_dir}/velodyne holds no SSSS/FFFFFF.bin scan to compare with')
    sources = {s['seq']: s for s in replay_sources(kitti_dir, calib, sorted({seq for seq, _, _ in scans}))}
    lidar = Lidar(replay_lidar_spec(), seed=seed)
    results = []
    for seq, frame, path in scans:
        src = sources[seq]
        replay = ReplaySequence(src['label_file'], src['calib_file'], src['oxts_file'], seq, seed,
                                max_range=lidar.spec.max_range)
        # the noise stream of the frame as tools/make_replay.py draws it: frames before it consume it first
        noise = np.random.default_rng([seed, seq, 2])
        for k in range(frame + 1):
            f = replay.frame(k)
            points = lidar.scan(f.prims, f.owner, f.ground, len(f.names), noise)[0]
        results.append((seq, frame, compare_frame(read_velodyne(path), points, f.boxes, f.names, f.track_ids)))
    return results


def render(results, kitti_dir):
    lines = []
    met = total = 0
    for seq, frame, res in results:
        lines += [f'Sequence {seq:04d}, frame {frame}: {res["points"][0]} real points, {res["points"][1]} replayed.',
                  '', '| track | class | range (m) | real pts | replay pts | ratio | box bottom (m) | '
                      'ground, real (m) | ground, replay (m) |', '|---|---|---|---|---|---|---|---|---|']
        for b in res['boxes']:
            ok = within_goal(b)
            met, total = met + ok, total + 1
            lines.append(f"| {b['track_id']} | {b['name']} | {b['range']:.1f} | {b['real']} | {b['replay']} | "
                         f"{b['ratio']:.2f}{'' if ok else ' (outside)'} | {b['bottom']:.2f} | "
                         f"{b['ground_real']:.2f} | {b['ground_replay']:.2f} |")
        lines += ['', '| range ring | real pts | replay pts | ratio |', '|---|---|---|---|']
        lines += [f"| {r['ring']} | {r['real']} | {r['replay']} | {r['ratio']:.2f} |" for r in res['rings']]
        lines.append('')
    goal = f'{POINT_RATIO_GOAL[0]:g}-{POINT_RATIO_GOAL[1]:g}x'
    lines.append(f'Goal (every labelled object within {goal} of its real point count): '
                 f'{met} of {total} objects within, {"met" if met == total else "NOT met"}.')
    lines.append('')
    lines.append(f'Ground: the median height of the points below box bottom + 0.5 m in a 0.5-2.5 m ring '
                 f'around each box, measured alike in both scans.')
    lines.append('')
    lines.append(footer(f'{kitti_dir} (real labels, calibration and scans)'))
    return '\n'.join(lines), met == total


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--kitti', required=True, help='KITTI tracking folder with label_02/, calib/, velodyne/')
    parser.add_argument('--calib', default=None, help='calibration for sequences without calib/SSSS.txt')
    parser.add_argument('--seed', type=int, default=0)
    add_write_flag(parser)
    args = parser.parse_args(argv)
    results = measure(args.kitti, args.calib, args.seed)
    body, ok = render(results, args.kitti)
    publish(SECTION, body, write=args.write)
    return results, ok


if __name__ == '__main__':
    run_main(main)
