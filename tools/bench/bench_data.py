"""Per-frame data preparation time on the real 123k-point KITTI scan, one core.

    python tools/bench/bench_data.py [--runs 300] [--write]

For each class config (reference box: the frame-0 object of sequence 0000 of that class; the
Van stands in for Car), one frame is: read the ``.bin`` scan, crop + canonicalize the
template with the reference box, crop the search area around its centre, pillarize both
(``prepare_sample``, test mode). Each stage and the whole chain are timed separately; medians
over ``--runs`` after a warm-up. A training pair (``make_training_pair``: jitter,
augmentation, random pillar order) is timed as well. Results go to the
``## Data preparation (tools/bench/bench_data.py)`` section of docs/benchmarks.md.
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import numba  # noqa: E402
import numpy as np  # noqa: E402

from pcdet_sot.config import cfg_from_yaml_file  # noqa: E402
from pcdet_sot.datasets import KittiTrackingDataset, SOTDatasetTemplate  # noqa: E402
from pcdet_sot.datasets.kitti import read_velodyne  # noqa: E402
from bench_report import add_write_flag, footer, publish  # noqa: E402
from tool_utils import KITTI_TRAINING, run_main  # noqa: E402

SECTION = '## Data preparation (tools/bench/bench_data.py)'
CLASSES = [('car', 'Van'), ('van', 'Van'), ('cyc', 'Cyclist'), ('ped', 'Pedestrian')]  # config, reference


def median_ms(fn, runs):
    """Median (thread CPU time, wall time) in ms of ``runs`` calls after a warm-up call. The CPU
    time of this (only) thread is what one core spends, even while other processes share it."""
    fn()  # warm-up (numba cache load, page cache)
    cpu, wall = [], []
    for _ in range(runs):
        c0, w0 = time.thread_time(), time.perf_counter()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    return 1e3 * float(np.median(cpu)), 1e3 * float(np.median(wall))


def bench_class(root, cfg_name, ref_name, runs):
    cfg = cfg_from_yaml_file(f'cfgs/dataset_configs/kitti_tracking_{cfg_name}.yaml')
    cfg.SPLITS = {'test': [0], 'train': [0]}
    frames = KittiTrackingDataset(cfg, 'test', root_path=root)
    proc = SOTDatasetTemplate(cfg, frames, training=False).processor
    ann = frames.get_frame('0000', 0)
    box = ann['boxes'][list(ann['names']).index(ref_name)]
    path = frames.velodyne_path('0000', 0)
    center = [box[0], box[1], 0.0]
    points = read_velodyne(path)
    template, search = proc.crop_template(points, box), proc.crop_search(points, box[:3])

    def chain():
        scan = read_velodyne(path)
        proc.prepare_sample(proc.crop_template(scan, box), proc.crop_search(scan, box[:3]), box[3:6], center)

    row = dict(config=cfg_name, ref=ref_name, points=points.shape[0], template_points=len(template),
               search_points=len(search),
               read=median_ms(lambda: read_velodyne(path), runs),
               template=median_ms(lambda: proc.crop_template(points, box), runs),
               search=median_ms(lambda: proc.crop_search(points, box[:3]), runs),
               pillarize=median_ms(lambda: proc.prepare_sample(template, search, box[3:6], center), runs),
               total=median_ms(chain, runs))
    train_cfg = cfg_from_yaml_file(f'cfgs/dataset_configs/kitti_tracking_{cfg_name}.yaml')
    train_cfg.SPLITS = {'train': [0]}
    train_cfg.CATEGORY = ref_name
    train = SOTDatasetTemplate(train_cfg, KittiTrackingDataset(train_cfg, 'train', root_path=root),
                               training=True, seed=0)
    ref_id = ann['obj_ids'][list(ann['names']).index(ref_name)]
    index = next(i for i, t in enumerate(train.tracklets) if t.obj_id == ref_id)
    row['train_pair'] = median_ms(lambda: train.make_training_pair(index, 0, 0), runs)
    with tempfile.TemporaryDirectory() as cache_dir:
        train_cfg.CROP_CACHE = {'ENABLED': True, 'PATH': cache_dir}
        cached = SOTDatasetTemplate(train_cfg, train.frame_dataset, training=True, seed=0)
        row['train_pair_cached'] = median_ms(lambda: cached.make_training_pair(index, 0, 0), runs)
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=300)
    parser.add_argument('--root', type=Path, default=KITTI_TRAINING, help='KITTI tracking training folder')
    add_write_flag(parser)
    args = parser.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    numba.set_num_threads(1)

    rows = [bench_class(args.root, name, ref, args.runs) for name, ref in CLASSES]
    stages = ('read', 'template', 'search', 'pillarize', 'total', 'train_pair', 'train_pair_cached')
    lines = ['| config | reference box | template / search points | read .bin | template crop | '
             'search crop | pillarize both | **whole frame** | training pair | training pair, crop cache |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        cells = [f'{r[k][0]:.2f} ({r[k][1]:.2f})' for k in stages]
        cells[4] = f'**{cells[4]}**'
        lines.append(f"| {r['config']} | {r['ref']} | {r['template_points']} / {r['search_points']} | "
                     + ' | '.join(cells) + ' |')
    table = '\n'.join(lines)
    body = f"""Per-frame preparation of the real scan `velodyne/0000/000000.bin` ({rows[0]['points']} points, 2 MB,
page cache warm) on one core: median of {args.runs} runs after a warm-up, in ms of CPU time of the
benchmark thread, wall-clock median in brackets (the 2 cores were shared with other jobs).

- whole frame = read `.bin` + template crop (points in the reference box, moved to its canonical
  frame) + search crop (the range around the box centre) + pillarization of both
  (`prepare_sample`, test mode), run as one chain; the other columns time each stage alone;
- reference box: the frame-0 object of that class (the Van for the Car config: frame 0 has no car);
- training pair = `make_training_pair` on that object, template and search from that frame (one
  scan read, centre jitter, flip / rotation / scaling of a pre-cropped search, random pillar order);
  with the crop cache (`CROP_CACHE.ENABLED`) the object's region is read from its small `.npy`
  file (written on the first call) instead of the scan.

{table}

Goal: <= 3 ms per frame for the 123k-point scan.

{footer(f'`velodyne/0000/000000.bin` and the labels of `{args.root}`', ' (1 used)')}"""
    publish(SECTION, body, write=args.write)


if __name__ == '__main__':
    run_main(main)
