"""The paper's KITTI table on the KITTI replay, from the files the repository ships.

    python tools/bench/bench_replay.py [--classes car ped van cyc] [--rerun] [--write]

Every number is of a file in ``checkpoints/kitti_replay/`` (one ``tools/test.py`` process per
run, one torch thread; ``results.json`` is reused unless ``--rerun``), on the replay test split
(sequences 19-20) of two renders: ``data/kitti_replay`` (seed 0, the training data's render) and
``data/kitti_replay_seed7`` (sequences 19-20 rendered with seed 7: other scenery, paint and
sensor noise). Rows per class: the paper's protocol (``TEST.MOTION_MODEL none``: search at the
previous box, every test tracklet) first; extra rows: the first-box-point filter. Each file's
dtype is in its row: float32 files (``tools/export_weights.py --dtype float32``) are their training
checkpoint's weights unrounded. Differences are paired by tracklet. Each shipped
file's fingerprint (its digest, and its Success on the first frames of sequence 19, rendered
apart: :func:`fingerprint`) holds it to its row (tests/test_shipped_replay.py). Prints the
``## KITTI replay: the paper's table (tools/bench/bench_replay.py)`` section, and writes it into
docs/benchmarks.md with ``--write``.
"""
import argparse
import json
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / 'tools')]  # this checkout's pcdet_sot; tools/

from pcdet_sot.config import cfg_from_yaml_file, set_experiment_names  # noqa: E402
from pcdet_sot.datasets.kitti import KittiTrackingDataset  # noqa: E402
from pcdet_sot.datasets.synthetic.replay import stale_replay_sequences  # noqa: E402
from pcdet_sot.tracking.bootstrap import bootstrap_interval, paired_difference  # noqa: E402
from pcdet_sot.tracking.metrics import precision_auc, success_auc  # noqa: E402
from pcdet_sot.utils.box_utils import points_in_box  # noqa: E402
from pcdet_sot.utils.checkpoint import load_checkpoint, model_identity  # noqa: E402
from bench_report import add_write_flag, footer, interval_text, publish, test_py_records  # noqa: E402
from tool_utils import KITTI_TRAINING, load_tool, run_main  # noqa: E402
from bench_levers import shipped_training  # noqa: E402
from pcdet_sot.tracking import diagnosis  # noqa: E402

SECTION = "## KITTI replay: the paper's table (tools/bench/bench_replay.py)"
CLASSES = {'car': 'Car', 'ped': 'Pedestrian', 'van': 'Van', 'cyc': 'Cyclist'}
# the paper's PillarTrack and SMAT on real KITTI scans (Success, Precision)
PAPER = {'PillarTrack': {'Car': (74.2, 85.1), 'Pedestrian': (59.7, 84.7), 'Van': (61.0, 69.2), 'Cyclist': (78.0, 95.0),
                         'mean by class': (68.2, 83.5), 'mean by frame': (66.8, 83.7)},
         'SMAT': {'Car': (71.9, 82.4), 'Pedestrian': (52.1, 81.5), 'Van': (41.4, 53.2), 'Cyclist': (61.2, 87.3),
                  'mean by class': (56.7, 76.1), 'mean by frame': (60.4, 79.5)}}
RENDERS = {'seed 0': ('data/kitti_replay', 0), 'seed 7': ('data/kitti_replay_seed7', 7)}
TEST_SEQUENCES = (19, 20)
BASELINES = ('previous', 'constant_velocity')
FINGERPRINT_FRAMES = 12   # the first frames of sequence 19: every class has a tracklet from frame 0


def cfg_file(c):
    return REPO / 'cfgs' / 'kitti_replay_models' / f'pillartrack_small_{c}.yaml'


def shipped_file(c):
    return REPO / 'checkpoints' / 'kitti_replay' / f'pillartrack_small_{c}.pth'


def run_plan(c, render):
    """``[(row key, test.py args, results.json path)]`` of class ``c`` on ``render``. A run's folder is
    named after what decides its numbers (the file's digest; the config's data and search frame,
    for the baselines), so a results.json is reused only for the same file and config."""
    data_path, _ = RENDERS[render]
    data = ['DATA_CONFIG.DATA_PATH', f'{data_path}/training']
    cfg = set_experiment_names(cfg_from_yaml_file(cfg_file(c)), cfg_file(c))
    folder = REPO / 'output' / 'kitti_replay_models' / cfg_file(c).stem
    render_tag = render.replace(' ', '')
    tag = f"shipped_{render_tag}_{load_checkpoint(shipped_file(c))['digest'][:16]}"
    args = ['--cfg_file', str(cfg_file(c)), '--ckpt', str(shipped_file(c)), '--extra_tag', tag, '--eval_tag',
            'paper', '--batch_size', '8', '--set', 'TEST.MOTION_MODEL', 'none', *data]
    plan = [(('PillarTrack', 'paper'), args, folder / tag / 'eval' / shipped_file(c).stem / 'test' / 'paper' /
             'results.json')]
    tag = f"baselines_{render_tag}_{model_identity(cfg)['input_hash']}"
    for base in BASELINES:
        args = ['--cfg_file', str(cfg_file(c)), '--tracker', base, '--extra_tag', tag, '--eval_tag', 'paper',
                '--set', *data]
        plan.append(((f'{base} baseline', 'paper'), args,
                     folder / tag / 'eval' / f'baseline_{base}' / 'test' / 'paper' / 'results.json'))
    return plan


def evaluate(plan, rerun):
    return {key: test_py_records(args, path, rerun) for key, args, path in plan}


def fingerprint(classes, kitti=KITTI_TRAINING, workdir=None):
    """``{class key: (Success, frames)}`` of each shipped file on the tracklets of its class in the
    first :data:`FINGERPRINT_FRAMES` frames of sequence 19, rendered (seed 0) from those frames'
    labels alone: minutes less than the table, and the same for the same file on any machine."""
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        src = Path(tmp) / 'src' / 'label_02'
        src.mkdir(parents=True)
        lines = (Path(kitti) / 'label_02' / '0019.txt').read_text().splitlines(keepends=True)
        (src / '0019.txt').write_text(''.join(ln for ln in lines if int(ln.split()[0]) < FINGERPRINT_FRAMES))
        out = Path(tmp) / 'out'
        load_tool('make_replay').main(['--kitti', str(src.parent), '--out', str(out), '--calib',
                                       str(Path(kitti) / 'calib' / '0000.txt')])
        result = {}
        for c in classes:
            res = load_tool('test').main(['--cfg_file', str(cfg_file(c)), '--ckpt', str(shipped_file(c)),
                                          '--output_root', str(Path(tmp) / 'eval'), '--set',
                                          'DATA_CONFIG.DATA_PATH', str(out / 'training'),
                                          'DATA_CONFIG.SPLITS.test', '[19]'])
            summary = next(iter(res.values()))['summary']['classes'][CLASSES[c]]
            result[c] = (round(summary['success'], 2), summary['frames'])
    return result


def test_scans(c, render):
    """The test split of class ``c``'s config on ``render`` (its labels and scans)."""
    data_cfg = cfg_from_yaml_file(cfg_file(c)).DATA_CONFIG
    data_cfg.DATA_PATH = f'{RENDERS[render][0]}/training'
    return KittiTrackingDataset(data_cfg, split='test')


def first_box_points(c, render, records):
    """``{tracklet: points in its first box}`` from the test scans."""
    ds = test_scans(c, render)
    return {r['tracklet']: int(points_in_box(ds.get_points(r['seq'], r['frame']), r['gt_box']).sum())
            for r in records if r['frame_index'] == 0}


def _scores(recs):
    return success_auc([r['iou'] for r in recs]), precision_auc([r['distance'] for r in recs])


def _row(label, recs):
    ci = bootstrap_interval(recs)
    s, p = _scores(recs)
    return (f'| {label} | {ci["tracklets"]} | {len(recs)} | {interval_text(s, ci["success"])} | '
            f'{interval_text(p, ci["precision"])} |')


def _diff(label, a, b):
    d = paired_difference(a, b)
    return d, (f"| {label} | {d['tracklets']} | {interval_text(d['success'], d['success_interval'], '+')} | "
               f"{interval_text(d['precision'], d['precision_interval'], '+')} |")


def class_lines(c, render, records):
    category = CLASSES[c]
    counts = first_box_points(c, render, records[('PillarTrack', 'paper')])
    visible = {t for t, n in counts.items() if n > 0}
    lines = [f'### {category}, render {render}', '', '| tracker (protocol) | tracklets | frames | Success [95% CI] | '
             'Precision [95% CI] |', '|---|---:|---:|---:|---:|']
    for (name, proto), recs in records.items():
        lines.append(_row(f'**{name}** (the shipped file)' if name == 'PillarTrack' else name, recs))
    for key in (('PillarTrack', 'paper'), ('constant_velocity baseline', 'paper')):
        lines.append(_row(f'{key[0]}, first-box-point filter (extra row)',
                          [r for r in records[key] if r['tracklet'] in visible]))
    lines += ['', '| difference, paired by tracklet (paper protocol) | tracklets | Success [95% CI] | '
                  'Precision [95% CI] |', '|---|---:|---:|---:|']
    pt = records[('PillarTrack', 'paper')]
    vs_cv, row = _diff('PillarTrack - constant velocity baseline', pt, records[('constant_velocity baseline', 'paper')])
    lines.append(row)
    return lines, vs_cv


def paper_table(results):
    """The paper's table: Success / Precision per class and the two means, per render."""
    cols = [CLASSES[c] for c in CLASSES if any(c == k[1] for k in results)] + ['mean by class', 'mean by frame']
    lines = ['| tracker | render | ' + ' | '.join(cols) + ' |', '|---|---|' + '---:|' * len(cols)]
    for name in ('PillarTrack', 'constant_velocity baseline'):
        for render in RENDERS:
            per = {CLASSES[c]: results[(render, c)][(name, 'paper')] for (r, c) in results if r == render}
            if not per:
                continue
            cells = {k: _scores(v) for k, v in per.items()}
            cells['mean by class'] = tuple(sum(v[i] for v in cells.values()) / len(cells) for i in (0, 1))
            cells['mean by frame'] = _scores([r for v in per.values() for r in v])
            label = '**PillarTrack** (the shipped files)' if name == 'PillarTrack' else name
            lines.append(f'| {label} | {render} | ' + ' | '.join(
                f'{cells[k][0]:.1f} / {cells[k][1]:.1f}' if k in cells else '' for k in cols) + ' |')
    for name, numbers in PAPER.items():
        lines.append(f'| the paper: {name} on real KITTI scans | | ' + ' | '.join(
            f'{numbers[k][0]} / {numbers[k][1]}' for k in cols) + ' |')
    return lines


def diagnosis_lines(c, render, records):
    """tools/diagnose_tracking.py's tables and two figures: the shipped file against the constant
    velocity baseline on class ``c`` of ``render``."""
    tool = load_tool('diagnose_tracking')
    ds = test_scans(c, render)
    a, b = records[('PillarTrack', 'paper')], records[('constant_velocity baseline', 'paper')]
    report = diagnosis.diagnose(a, b, diagnosis.frame_attributes(ds, a))
    names = ('PillarTrack', 'constant velocity')
    figures = tool.lost_figures(ds, a, b, report['lost']['a'], names, REPO / 'docs' / 'figures' / 'replay_lost', 2)
    text = tool.format_markdown(report, names).replace('\n### ', '\n#### ')
    return ([f'### Where {CLASSES[c]} is lost, render {render} (tools/diagnose_tracking.py: the shipped file = A, '
             f'the constant velocity baseline = B)', '', text, '', 'Figures: ' +
             ', '.join(f'`{p.relative_to(REPO)}`' for p in figures) + '.', ''])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--classes', nargs='+', default=list(CLASSES), choices=list(CLASSES))
    parser.add_argument('--rerun', action='store_true', help='evaluate again even where results.json exists')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    stamps = {}
    for render, (data_path, seed) in RENDERS.items():
        stale = stale_replay_sequences(REPO / data_path, TEST_SEQUENCES, seed=seed)
        if stale:
            raise SystemExit(f'the replay data in {data_path} is not what tools/make_replay.py makes now: {stale}; '
                             f'make it with the command in {SECTION!r}')
        stamps[render] = json.loads((REPO / data_path / 'training' / 'replay' / '0019.json').read_text())
    results, details, goals = {}, [], []
    for c in args.classes:
        for render in RENDERS:
            records = evaluate(run_plan(c, render), args.rerun)
            results[(render, c)] = records
            lines, vs_cv = class_lines(c, render, records)
            details += lines + ['']
            goals.append((c, render, vs_cv))
    prints = fingerprint(args.classes)
    lines = paper_table(results) + ['']
    short = set()   # the classes that miss their goal on a render: diagnosed below, as Car always is
    for c, render, d in goals:
        lo = d['success_interval'][0]
        met = lo > (5 if c == 'car' else 0)
        verdict = (('goal met' if met else 'goal NOT met') + ' (Car: a lower bound above +5)' if c == 'car'
                   else ('ahead' if met else 'not ahead') + ' of the baseline')
        if not met:
            short.add(c)
        lines.append(f"- {CLASSES[c]}, render {render}: PillarTrack - constant velocity {d['success']:+.1f} Success, "
                     f"paired lower 95% bound {lo:+.1f}: **{verdict}**.")
    lines += ['', '| shipped file | dtype | digest | fingerprint: Success on sequence 19, frames 0-'
                  f'{FINGERPRINT_FRAMES - 1} (frames) | exported from | chosen |', '|---|---|---|---:|---|---|']
    for c in args.classes:
        state = load_checkpoint(shipped_file(c))
        dtype = str(next(v for v in state['model_state'].values() if v.is_floating_point()).dtype).split('.')[-1]
        lines.append(f"| `{shipped_file(c).relative_to(REPO)}` | {dtype} | {state['digest'][:16]} | "
                     f"{prints[c][0]:.2f} ({prints[c][1]}) | {state['exported_from']}, epoch {state['epoch']} | "
                     f"{shipped_training(c)[1]} |")
    lines += ['', 'Training (one torch thread each):', '', '```bash']
    lines += [shipped_training(c)[0] for c in args.classes]
    lines += ['```']
    lines += [''] + details
    for c in [c for c in args.classes if c == 'car' or c in short]:
        lines += diagnosis_lines(c, 'seed 0', results[('seed 0', c)])
    seeds = ', '.join(f"{render}: `{data_path}` (replay version {stamps[render]['replay_version']}, generator "
                      f"version {stamps[render]['generator_version']})" for render, (data_path, _) in RENDERS.items())
    lines += ['Renders: ' + seeds + '. Made by `python tools/make_replay.py --kitti ../shared/data/kitti_tracking/'
              'training --calib ../shared/data/kitti_tracking/training/calib/0000.txt --out data/kitti_replay --jobs 2` '
              'and the same with `--out data/kitti_replay_seed7 --sequences 19 20 --seed 7` (calibration 0000 for '
              'every sequence, no oxts: scenery fixed relative to the sensor). The paper\'s numbers are on real '
              'scans, ours on replayed scans of the same labels. How the files were trained: the levers section.',
              '', footer('data/kitti_replay, data/kitti_replay_seed7 (test split, sequences 19-20)')]
    publish(SECTION, '\n'.join(lines), write=args.write)


if __name__ == '__main__':
    run_main(main)
