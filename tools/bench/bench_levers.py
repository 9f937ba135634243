"""Car training levers on the KITTI replay validation split (sequences 17-18), paper protocol.

    python tools/bench/bench_levers.py [--rerun] [--write]

Each lever is a training run of ``cfgs/kitti_replay_models/pillartrack_small_car.yaml`` (the
commands in the section). Every checkpoint of a run is evaluated on the validation split (one
``tools/test.py`` process, one torch thread; ``results.json`` is reused unless ``--rerun``): that
is the run's learning curve (``docs/figures/levers_car_val.png``), and the run's best checkpoint
by validation Success is the one it would ship. That checkpoint is paired by tracklet against the
current recipe (the shipped file of the commit before the levers), with 95% bootstrap intervals;
the levers are chosen here, never on the test split. Prints the
``## KITTI replay: Car levers on the validation split (tools/bench/bench_levers.py)`` section and writes
it into docs/benchmarks.md with ``--write``.
"""
import argparse
import shlex
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / 'tools')]  # this checkout's pcdet_sot; tools/

from pcdet_sot.tracking.bootstrap import bootstrap_interval, paired_difference  # noqa: E402
from pcdet_sot.tracking.metrics import precision_auc, success_auc  # noqa: E402
from pcdet_sot.utils.checkpoint import checkpoint_epoch, list_checkpoints  # noqa: E402
from bench_report import add_write_flag, footer, interval_text, publish, test_py_records  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## KITTI replay: Car levers on the validation split (tools/bench/bench_levers.py)'
CFG = 'cfgs/kitti_replay_models/pillartrack_small_car.yaml'
RUNS = REPO / 'output' / 'kitti_replay_models' / 'pillartrack_small_car'
FIGURE = REPO / 'docs' / 'figures' / 'levers_car_val.png'
SPLIT = 'val'
Z_WEIGHT = {w: ['MODEL.HEAD.LOSS_CONFIG.CODE_WEIGHTS', f'[1.0,1.0,{w},1.0,1.0]'] for w in (1.5, 9.0)}
ABSOLUTE_Z = ['DATA_CONFIG.SEARCH_FRAME_Z', 'absolute', 'DATA_CONFIG.POINT_CLOUD_RANGE', '[-3.2,-3.2,-3.0,3.2,3.2,1.0]',
              'DATA_CONFIG.SEARCH_OFFSET', '[1.6,1.6]', *Z_WEIGHT[1.5]]
PREVIOUS_BOX_Z = ['DATA_CONFIG.SEARCH_FRAME_Z', 'previous_box', 'DATA_CONFIG.POINT_CLOUD_RANGE',
                  '[-3.2,-3.2,-2.0,3.2,3.2,2.0]', 'DATA_CONFIG.SEARCH_OFFSET', '[1.6,1.6,0.4]']
BASELINE_COMMIT = '719f24b'   # the last commit with the current recipe's shipped file
BASELINE = (f'current recipe: the shipped file of {BASELINE_COMMIT} (absolute z, z loss weight 1.5, 5000 iterations)',
            'checkpoints/kitti_replay/pillartrack_small_car.pth', ABSOLUTE_Z)
SHORT = ['--epochs', '10', '--max_iters_per_epoch', '500', '--set', 'OPTIMIZATION.DECAY_STEP_LIST', '[7,9]']
LONG = ['--epochs', '20', '--max_iters_per_epoch', '1000', '--set', 'OPTIMIZATION.DECAY_STEP_LIST', '[14,18]']
# name -> (extra_tag, --set overrides of training and evaluation, training schedule flags, epochs evaluated
# (None: every checkpoint))
LEVERS = {
    'search frame at the previous box z (+-0.4 m z jitter), z loss weight 1.5, 5000 iterations':
        ('zref5k', PREVIOUS_BOX_Z + Z_WEIGHT[1.5], SHORT, (4, 10)),
    'the same, 20000 iterations, stopped after epoch 8 of 20 (z still ignored)':
        ('zref20k', PREVIOUS_BOX_Z + Z_WEIGHT[1.5], LONG, (8,)),
    'search frame at the previous box z, z loss weight 9, 5000 iterations':
        ('zref5k_zw9', PREVIOUS_BOX_Z + Z_WEIGHT[9.0], SHORT, (4, 10)),
    'search frame at the previous box z, z loss weight 9, the 20000-iteration (4x) schedule, stopped after epoch 16 of 20':
        ('zref20k_zw9', PREVIOUS_BOX_Z + Z_WEIGHT[9.0], LONG, None),
}


def evaluate(ckpt, sets, out_tag, rerun, oracle=()):
    """Records of ``ckpt`` on the validation split (evaluated unless its results.json exists), with
    the ``oracle`` runs of tools/test.py (the ground truth given to the tracker) when named."""
    name = f'epoch_{checkpoint_epoch(ckpt)}' if checkpoint_epoch(ckpt) is not None else Path(ckpt).stem
    name += f"_oracle_{'+'.join(oracle)}" if oracle else ''
    path = RUNS / out_tag / 'eval' / name / SPLIT / 'levers' / 'results.json'
    args = ['--cfg_file', CFG, '--ckpt', str(ckpt), '--split', SPLIT, '--extra_tag', out_tag,
            '--eval_tag', 'levers', '--batch_size', '8', *(['--oracle', *oracle] if oracle else []), '--set', *sets]
    return test_py_records(args, path, rerun)


def baseline_file():
    """The current recipe's shipped file, read from the git history into the run folder."""
    path = RUNS / 'current_recipe' / f'pillartrack_small_car_{BASELINE_COMMIT}.pth'
    if not path.is_file():
        blob = subprocess.run(['git', 'show', f'{BASELINE_COMMIT}:{BASELINE[1]}'], cwd=REPO, check=True,
                              capture_output=True).stdout
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(blob)
    return path


ORACLES = {'(a) search at the ground truth': ('search_at_gt',),
           '(b) template cut from the previous ground truth': ('template_from_gt',),
           '(a) and (b)': ('search_at_gt', 'template_from_gt')}


def oracle_lines(entries, rerun):
    """Each ``(label, ckpt, sets, out_tag)`` plain and under each oracle: how much of its error is
    the network's own (left with both oracles) and how much is drift (gone with them)."""
    lines = ['', 'Oracle runs (tools/test.py --oracle, validation split): the tracker is given the ground truth '
                 'before each step, so what is left is the network\'s own error:', '',
             '| checkpoint | plain | ' + ' | '.join(ORACLES) + ' |', '|---|---:|' + '---:|' * len(ORACLES)]
    for label, ckpt, sets, tag in entries:
        cells = [success(evaluate(ckpt, sets, tag, rerun))]
        cells += [success(evaluate(ckpt, sets, tag, rerun, oracle)) for oracle in ORACLES.values()]
        lines.append(f'| {label} | ' + ' | '.join(f'{v:.1f}' for v in cells) + ' |')
    return lines


def curve(tag, sets, rerun, epochs=None):
    """``{epoch: records}`` of the checkpoints of run ``tag`` (those of ``epochs``; None: every one)."""
    ckpts = [c for c in list_checkpoints(RUNS / tag / 'ckpt') if epochs is None or checkpoint_epoch(c) in epochs]
    if not ckpts:
        raise FileNotFoundError(f'no checkpoint_epoch_N.pth in {RUNS / tag / "ckpt"}: train the lever first '
                                f'(the command is in {SECTION!r})')
    return {checkpoint_epoch(c): evaluate(c, sets, tag, rerun) for c in ckpts}


def success(records):
    return success_auc([r['iou'] for r in records])


def plot(curves, baseline):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, per_epoch in curves.items():
        epochs = sorted(per_epoch)
        schedule = LEVERS[name][2]
        per = int(schedule[schedule.index('--max_iters_per_epoch') + 1])   # iterations of 8 pairs per epoch
        ax.plot([e * per for e in epochs], [success(per_epoch[e]) for e in epochs], marker='o', label=name[:70])
    ax.axhline(success(baseline), color='k', linestyle='--', label='current recipe (shipped file)')
    ax.set_xlabel('training iterations (8 pairs each)')
    ax.set_ylabel('validation Success (sequences 17-18, Car)')
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=110)
    plt.close(fig)


def section(curves, baseline, oracles):
    base_ci = bootstrap_interval(baseline)
    lines = [f'Car, paper protocol (search at the previous box, every tracklet), validation split ({SPLIT}: '
             f'sequences 17-18, {base_ci["tracklets"]} tracklets, {len(baseline)} frames). Each run\'s '
             f'checkpoints are evaluated on it; *best* is the run\'s best epoch by validation Success (the one '
             f'it would ship), *last* its final epoch. Differences: paired by tracklet against the current '
             f'recipe, 95% bootstrap intervals. Learning curves: `{FIGURE.relative_to(REPO)}`.', '',
             '| run | epochs evaluated | best epoch | Success, best [95% CI] | Precision, best | '
             'best - current recipe, Success [95% CI] | Success, last | last - current recipe [95% CI] |',
             '|---|---:|---:|---:|---:|---:|---:|---:|',
             f'| {BASELINE[0]} | 1 | | {interval_text(success(baseline), base_ci["success"])} | '
             f'{precision_auc([r["distance"] for r in baseline]):.1f} | | | |']
    for name, per_epoch in curves.items():
        best = max(per_epoch, key=lambda e: (success(per_epoch[e]), e))
        last = max(per_epoch)
        d_best, d_last = paired_difference(per_epoch[best], baseline), paired_difference(per_epoch[last], baseline)
        ci = bootstrap_interval(per_epoch[best])
        lines.append(f'| {name} | {len(per_epoch)} | {best} | '
                     f'{interval_text(success(per_epoch[best]), ci["success"])} | '
                     f'{precision_auc([r["distance"] for r in per_epoch[best]]):.1f} | '
                     f'{interval_text(d_best["success"], d_best["success_interval"], "+")} | '
                     f'{success(per_epoch[last]):.1f} | '
                     f'{interval_text(d_last["success"], d_last["success_interval"], "+")} |')
    lines += ['', 'Validation Success per epoch:', '', '| run | ' + ' | '.join(
        f'{e}' for e in range(1, 1 + max(max(c) for c in curves.values()))) + ' |',
              '|---|' + '---:|' * max(max(c) for c in curves.values())]
    for name, per_epoch in curves.items():
        cells = [f'{success(per_epoch[e]):.1f}' if e in per_epoch else '' for e in
                 range(1, 1 + max(max(c) for c in curves.values()))]
        lines.append(f'| {name.split(" (")[0]} | ' + ' | '.join(cells) + ' |')
    lines += oracles
    lines += ['', 'Training commands (one torch thread each):', '', '```bash']
    for name, (tag, sets, schedule, _) in LEVERS.items():
        flags = ' '.join(shlex.quote(t) for t in schedule + sets)
        lines.append(f'OMP_NUM_THREADS=1 python tools/train.py --cfg_file {CFG} --workers 0 --fix_random_seed '
                     f'--extra_tag {tag} {flags}')
    lines += ['```', '', footer(f'data/kitti_replay (tools/make_replay.py, seed 0), split {SPLIT}')]
    return '\n'.join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rerun', action='store_true', help='evaluate again even where results.json exists')
    parser.add_argument('--levers', nargs='+', default=list(LEVERS), choices=list(LEVERS), metavar='NAME')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    baseline = evaluate(baseline_file(), BASELINE[2], 'current_recipe', args.rerun)
    curves = {name: curve(LEVERS[name][0], LEVERS[name][1], args.rerun, LEVERS[name][3]) for name in args.levers}
    plot(curves, baseline)
    name = max(curves, key=lambda n: max(success(r) for r in curves[n].values()))   # the run that ships
    best = max(curves[name], key=lambda e: (success(curves[name][e]), e))
    tag, sets = LEVERS[name][0], LEVERS[name][1]
    oracles = oracle_lines([(BASELINE[0].split(':')[0], baseline_file(), BASELINE[2], 'current_recipe'),
                            (f'the best run ({tag}), epoch {best}', RUNS / tag / 'ckpt' / f'checkpoint_epoch_{best}.pth',
                             sets, tag)], args.rerun)
    publish(SECTION, section(curves, baseline, oracles), args.write)


if __name__ == '__main__':
    run_main(main)
