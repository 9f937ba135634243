"""Training levers of the KITTI replay models on the validation split (sequences 17-18), paper protocol.

    python tools/bench/bench_levers.py [--classes car ped van cyc] [--rerun] [--write]

Each lever is a training run of ``cfgs/kitti_replay_models/pillartrack_small_<class>.yaml`` with
the flags of :data:`CLASSES` (the commands are in the section). Every evaluated checkpoint of a run
is tracked on the validation split (one ``tools/test.py`` process, one torch thread;
``results.json`` is reused unless ``--rerun``): that is the run's learning curve
(``docs/figures/levers_<class>_val.png``), and the run's best checkpoint by validation Success is
the one it would ship. It is paired by tracklet against the current recipe (the file shipped at
the commit before the levers), with 95% bootstrap intervals; the levers are chosen here, never on
the test split. Each run is evaluated with its own search frame and grid (``--set``), so a result
stays that of its run when a config's defaults change. Prints the
``## KITTI replay: training levers on the validation split (tools/bench/bench_levers.py)`` section
and writes it into docs/benchmarks.md with ``--write``.
"""
import argparse
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / 'tools')]  # this checkout's pcdet_sot; tools/

from pcdet_sot.tracking.bootstrap import bootstrap_interval, paired_difference  # noqa: E402
from pcdet_sot.tracking.metrics import precision_auc, success_auc  # noqa: E402
from pcdet_sot.utils.checkpoint import checkpoint_epoch, list_checkpoints  # noqa: E402
from bench_report import add_write_flag, footer, interval_text, publish, test_py_records  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## KITTI replay: training levers on the validation split (tools/bench/bench_levers.py)'
SPLIT = 'val'
RUNS = REPO / 'output' / 'kitti_replay_models'


def search_frame(half, offset, voxel, z='absolute', z_weight=1.5, xy_weight=1.0):
    """``--set`` pairs of a search area of +-``half`` m at ``voxel`` m pillars, centre jitter +-``offset``
    m: z absolute (the range [-3, 1] m of the sensor frame) or at the previous box (+-2 m around it,
    +-0.4 m of z jitter), with the loss weights ``xy_weight`` on x and y and ``z_weight`` on z."""
    zr, zo = ((-3.0, 1.0), []) if z == 'absolute' else ((-2.0, 2.0), [0.4])
    return ['DATA_CONFIG.SEARCH_FRAME_Z', z,
            'DATA_CONFIG.POINT_CLOUD_RANGE', f'[{-half},{-half},{zr[0]},{half},{half},{zr[1]}]',
            'DATA_CONFIG.SEARCH_OFFSET', '[' + ','.join(str(v) for v in [offset, offset, *zo]) + ']',
            'DATA_CONFIG.DATA_PROCESSOR.VOXEL_SIZE', f'[{voxel},{voxel},4.0]',
            'MODEL.HEAD.LOSS_CONFIG.CODE_WEIGHTS', f'[{xy_weight},{xy_weight},{z_weight},1.0,1.0]']


def schedule(epochs, decay, iters=None, init=None):
    """tools/train.py flags of a run of ``epochs`` (``iters`` iterations each; None: the whole train
    split), the LR decayed at ``decay``, from the weights of ``init`` (a repository path) when named."""
    return (['--epochs', str(epochs)] + (['--max_iters_per_epoch', str(iters)] if iters else [])
            + (['--pretrained_model', init] if init else [])
            + ['--set', 'OPTIMIZATION.DECAY_STEP_LIST', f'[{decay[0]},{decay[1]}]'])


@dataclass(frozen=True)
class Lever:
    tag: str                 # the run's --extra_tag
    sets: list               # --set pairs of training and evaluation (:func:`search_frame`)
    flags: list              # tools/train.py schedule flags (:func:`schedule`)
    iters_per_epoch: int     # iterations of 8 pairs per epoch (the learning curve's x axis)
    epochs: tuple = None     # the epochs evaluated (None: every checkpoint of the run)


@dataclass(frozen=True)
class ClassLevers:
    label: str
    baseline_commit: str     # the last commit whose shipped file is of the current recipe
    baseline_recipe: str
    baseline_sets: list
    levers: dict = field(default_factory=dict)   # row name -> Lever
    shipped: str = None      # the tag of the lever whose best epoch ships; None: the current recipe's file stays
    oracles: bool = False    # the oracle runs of the baseline and the shipped run
    baseline_flags: list = field(default_factory=lambda: schedule(10, (7, 9), 500))   # how the current file was trained

    def cfg(self, key):
        return f'cfgs/kitti_replay_models/pillartrack_small_{key}.yaml'


CAR_PREVIOUS_BOX = search_frame(3.2, 1.6, 0.2, 'previous_box', 9.0)
CAR_RUN = 'output/kitti_replay_models/pillartrack_small_car/zref20k_zw9/ckpt/checkpoint_epoch_{}.pth'
CAR_INIT_EPOCH = 16   # the Car file shipped when the other classes' runs started
CLASSES = {
    'car': ClassLevers('Car', '719f24b', 'absolute z, z loss weight 1.5, 5000 iterations',
                       search_frame(3.2, 1.6, 0.2), {
        'search frame at the previous box z (+-0.4 m z jitter), z loss weight 1.5, 5000 iterations':
            Lever('zref5k', search_frame(3.2, 1.6, 0.2, 'previous_box'), schedule(10, (7, 9), 500), 500, (4, 10)),
        'the same, 20000 iterations, stopped after epoch 8 of 20 (z still ignored)':
            Lever('zref20k', search_frame(3.2, 1.6, 0.2, 'previous_box'), schedule(20, (14, 18), 1000), 1000, (8,)),
        'search frame at the previous box z, z loss weight 9, 5000 iterations':
            Lever('zref5k_zw9', CAR_PREVIOUS_BOX, schedule(10, (7, 9), 500), 500, (4, 10)),
        'search frame at the previous box z, z loss weight 9, the 20000-iteration (4x) schedule':
            Lever('zref20k_zw9', CAR_PREVIOUS_BOX, schedule(20, (14, 18), 1000), 1000),
    }, shipped='zref20k_zw9', oracles=True),
    'ped': ClassLevers('Pedestrian', 'e2a0cea', 'absolute z, z loss weight 1.5, 5000 iterations',
                       search_frame(1.2, 0.6, 0.075, xy_weight=1.5), {
        "the Car recipe: search frame at the previous box z, z loss weight 9, 24 epochs (13800 iterations)":
            Lever('zref24e_zw9', search_frame(1.2, 0.6, 0.075, 'previous_box', 9.0), schedule(24, (17, 22)), 575,
                  (6, 12, 17, 20, 22, 23, 24)),
    }, shipped='zref24e_zw9'),
    'van': ClassLevers('Van', 'e2a0cea', "absolute z, z loss weight 1.5, KITTI's +-6.4 m area at 0.4 m, 2500 "
                       'iterations', search_frame(6.4, 3.2, 0.4), {
        f'the Car recipe and grid (+-3.2 m at 0.2 m), from the Car run\'s epoch {CAR_INIT_EPOCH}, 12 epochs '
        '(3000 iterations)':
            Lever('carinit12e', CAR_PREVIOUS_BOX, schedule(12, (9, 11), init=CAR_RUN.format(CAR_INIT_EPOCH)), 250),
    }, shipped='carinit12e'),
    'cyc': ClassLevers('Cyclist', 'e2a0cea', 'absolute z, z loss weight 1.5, 1920 iterations',
                       search_frame(1.6, 0.8, 0.1), {
        f"the Car recipe at the Cyclist grid (+-1.6 m at 0.1 m), from the Car run's epoch {CAR_INIT_EPOCH}, "
        '16 epochs (3072 iterations)':
            Lever('carinit16e', search_frame(1.6, 0.8, 0.1, 'previous_box', 9.0),
                  schedule(16, (12, 15), init=CAR_RUN.format(CAR_INIT_EPOCH)), 192),
    }, shipped='carinit16e'),
}


def evaluate(key, ckpt, sets, out_tag, rerun, oracle=()):
    """Records of ``ckpt`` on the validation split (evaluated unless its results.json exists), with
    the ``oracle`` runs of tools/test.py (the ground truth given to the tracker) when named."""
    name = f'epoch_{checkpoint_epoch(ckpt)}' if checkpoint_epoch(ckpt) is not None else Path(ckpt).stem
    name += f"_oracle_{'+'.join(oracle)}" if oracle else ''
    path = RUNS / f'pillartrack_small_{key}' / out_tag / 'eval' / name / SPLIT / 'levers' / 'results.json'
    args = ['--cfg_file', CLASSES[key].cfg(key), '--ckpt', str(ckpt), '--split', SPLIT, '--extra_tag', out_tag,
            '--eval_tag', 'levers', '--batch_size', '8', *(['--oracle', *oracle] if oracle else []), '--set', *sets]
    return test_py_records(args, path, rerun)


def baseline_file(key):
    """The current recipe's shipped file of class ``key``, read from the git history into its run folder."""
    commit = CLASSES[key].baseline_commit
    path = RUNS / f'pillartrack_small_{key}' / 'current_recipe' / f'pillartrack_small_{key}_{commit}.pth'
    if not path.is_file():
        blob = subprocess.run(['git', 'show', f'{commit}:checkpoints/kitti_replay/pillartrack_small_{key}.pth'],
                              cwd=REPO, check=True, capture_output=True).stdout
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(blob)
    return path


ORACLES = {'(a) search at the ground truth': ('search_at_gt',),
           '(b) template cut from the previous ground truth': ('template_from_gt',),
           '(a) and (b)': ('search_at_gt', 'template_from_gt')}


def oracle_lines(key, entries, rerun):
    """Each ``(label, ckpt, sets, out_tag)`` plain and under each oracle: how much of its error is
    the network's own (left with both oracles) and how much is drift (gone with them)."""
    lines = ['', 'Oracle runs (tools/test.py --oracle, validation split): the tracker is given the ground truth '
                 'before each step, so what is left is the network\'s own error:', '',
             '| checkpoint | plain | ' + ' | '.join(ORACLES) + ' |', '|---|---:|' + '---:|' * len(ORACLES)]
    for label, ckpt, sets, tag in entries:
        cells = [success(evaluate(key, ckpt, sets, tag, rerun))]
        cells += [success(evaluate(key, ckpt, sets, tag, rerun, oracle)) for oracle in ORACLES.values()]
        lines.append(f'| {label} | ' + ' | '.join(f'{v:.1f}' for v in cells) + ' |')
    return lines


def curve(key, lever, rerun):
    """``{epoch: records}`` of the evaluated checkpoints of ``lever``'s run."""
    ckpts = [c for c in list_checkpoints(RUNS / f'pillartrack_small_{key}' / lever.tag / 'ckpt')
             if lever.epochs is None or checkpoint_epoch(c) in lever.epochs]
    if not ckpts:
        raise FileNotFoundError(f'no checkpoint_epoch_N.pth of the {key} run {lever.tag!r}: train the lever first '
                                f'(the command is in {SECTION!r})')
    return {checkpoint_epoch(c): evaluate(key, c, lever.sets, lever.tag, rerun) for c in ckpts}


def success(records):
    return success_auc([r['iou'] for r in records])


def best_epoch(per_epoch):
    return max(per_epoch, key=lambda e: (success(per_epoch[e]), e))


def figure_path(key):
    return REPO / 'docs' / 'figures' / f'levers_{key}_val.png'


def plot(key, curves, baseline):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, per_epoch in curves.items():
        epochs = sorted(per_epoch)
        per = CLASSES[key].levers[name].iters_per_epoch
        ax.plot([e * per for e in epochs], [success(per_epoch[e]) for e in epochs], marker='o', label=name[:70])
    ax.axhline(success(baseline), color='k', linestyle='--', label='current recipe (shipped file)')
    ax.set_xlabel('training iterations (8 pairs each)')
    ax.set_ylabel(f'validation Success (sequences 17-18, {CLASSES[key].label})')
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    figure_path(key).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(figure_path(key), dpi=110)
    plt.close(fig)


def class_lines(key, curves, baseline, oracles):
    """The subsection of class ``key``: the runs against the current recipe, the Success per epoch,
    the oracle runs and the training commands."""
    spec = CLASSES[key]
    base_ci = bootstrap_interval(baseline)
    lines = [f'### {spec.label}', '',
             f'Validation split ({SPLIT}: sequences 17-18, {base_ci["tracklets"]} tracklets, {len(baseline)} frames). '
             f'Learning curves: `{figure_path(key).relative_to(REPO)}`.', '',
             '| run | epochs evaluated | best epoch | Success, best [95% CI] | Precision, best | '
             'best - current recipe, Success [95% CI] | Success, last | last - current recipe [95% CI] |',
             '|---|---:|---:|---:|---:|---:|---:|---:|',
             f'| current recipe: the shipped file of {spec.baseline_commit} ({spec.baseline_recipe}) | 1 | | '
             f'{interval_text(success(baseline), base_ci["success"])} | '
             f'{precision_auc([r["distance"] for r in baseline]):.1f} | | | |']
    for name, per_epoch in curves.items():
        best, last = best_epoch(per_epoch), max(per_epoch)
        d_best, d_last = paired_difference(per_epoch[best], baseline), paired_difference(per_epoch[last], baseline)
        ci = bootstrap_interval(per_epoch[best])
        lines.append(f'| {name} | {len(per_epoch)} | {best} | '
                     f'{interval_text(success(per_epoch[best]), ci["success"])} | '
                     f'{precision_auc([r["distance"] for r in per_epoch[best]]):.1f} | '
                     f'{interval_text(d_best["success"], d_best["success_interval"], "+")} | '
                     f'{success(per_epoch[last]):.1f} | '
                     f'{interval_text(d_last["success"], d_last["success_interval"], "+")} |')
    top = max(max(c) for c in curves.values())
    lines += ['', 'Validation Success per epoch:', '', '| run | ' + ' | '.join(f'{e}' for e in range(1, 1 + top)) + ' |',
              '|---|' + '---:|' * top]
    for name, per_epoch in curves.items():
        cells = [f'{success(per_epoch[e]):.1f}' if e in per_epoch else '' for e in range(1, 1 + top)]
        lines.append(f'| {spec.levers[name].tag} | ' + ' | '.join(cells) + ' |')
    lines += oracles + ['', 'Training commands (one torch thread each):', '', '```bash']
    lines += [training_command(key, lever.tag) for lever in spec.levers.values()]
    return lines + ['```', '']


def training_command(key, tag):
    """The tools/train.py command of the run ``tag`` of class ``key`` (None: the current recipe's)."""
    spec = CLASSES[key]
    lever = next((lv for lv in spec.levers.values() if lv.tag == tag), None)
    if tag is not None and lever is None:
        raise KeyError(f'no {key} lever with the tag {tag!r}; the levers: {[lv.tag for lv in spec.levers.values()]}')
    tag, flags = ('r5k', spec.baseline_flags + spec.baseline_sets) if lever is None else (tag, lever.flags + lever.sets)
    return (f'OMP_NUM_THREADS=1 python tools/train.py --cfg_file {spec.cfg(key)} --workers 0 --fix_random_seed '
            f'--extra_tag {tag} ' + ' '.join(shlex.quote(t) for t in flags))


def shipped_training(key):
    """``(command, how its epoch was chosen)`` of the run that made class ``key``'s shipped file."""
    spec = CLASSES[key]
    if spec.shipped is None:
        return training_command(key, None), f'the last epoch (the current recipe, kept: {SECTION[3:]})'
    return training_command(key, spec.shipped), f'the best epoch by validation Success ({SECTION[3:]})'


def class_section(key, rerun):
    spec = CLASSES[key]
    baseline = evaluate(key, baseline_file(key), spec.baseline_sets, 'current_recipe', rerun)
    curves = {name: curve(key, lever, rerun) for name, lever in spec.levers.items()}
    plot(key, curves, baseline)
    oracles = []
    if spec.oracles:
        name = next(n for n, lv in spec.levers.items() if lv.tag == spec.shipped)   # the run that ships
        lever, best = spec.levers[name], best_epoch(curves[name])
        ckpt = RUNS / f'pillartrack_small_{key}' / lever.tag / 'ckpt' / f'checkpoint_epoch_{best}.pth'
        oracles = oracle_lines(key, [('current recipe', baseline_file(key), spec.baseline_sets, 'current_recipe'),
                                     (f'the best run ({lever.tag}), epoch {best}', ckpt, lever.sets, lever.tag)],
                               rerun)
    return class_lines(key, curves, baseline, oracles)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rerun', action='store_true', help='evaluate again even where results.json exists')
    parser.add_argument('--classes', nargs='+', default=list(CLASSES), choices=list(CLASSES))
    add_write_flag(parser)
    args = parser.parse_args(argv)
    lines = ['Paper protocol (search at the previous box, every tracklet). Each run\'s checkpoints are evaluated '
             'on the validation split; *best* is the run\'s best epoch by validation Success (the one it would '
             'ship), *last* its final epoch. Differences: paired by tracklet against the current recipe, 95% '
             'bootstrap intervals. Every run is listed, those that did not help too.', '']
    for key in args.classes:
        lines += class_section(key, args.rerun)
    lines.append(footer(f'data/kitti_replay (tools/make_replay.py, seed 0), split {SPLIT}'))
    publish(SECTION, '\n'.join(lines), args.write)


if __name__ == '__main__':
    run_main(main)
