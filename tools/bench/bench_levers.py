"""Training levers of the KITTI replay models on the validation split (sequences 17-18), paper protocol.

    python tools/bench/bench_levers.py [--classes car ped van cyc] [--rerun] [--write]

Each lever is a training run of ``cfgs/kitti_replay_models/pillartrack_small_<class>.yaml`` with
the flags of :data:`CLASSES` (the commands are in the section). Every evaluated checkpoint of a run
is tracked on the validation split (one ``tools/test.py`` process, one torch thread;
``results.json`` is reused unless ``--rerun``): that is the run's learning curve
(``docs/figures/levers_<class>_val.png``), and the run's best checkpoint by validation Success is
the one it would ship. It is paired by tracklet against the current recipe (the file shipped at
the commit before the levers) or against the run it names (``Lever.against``: a control trained
the same way but for the lever, evaluated on the same validation render), with 95% bootstrap
intervals, best epoch against best epoch and last against last; the levers are chosen here, never on
the test split. Each run is evaluated with its own search frame and grid (``--set``), so a result
stays that of its run when a config's defaults change. Prints the
``## KITTI replay: training levers on the validation split (tools/bench/bench_levers.py)`` section
and writes it into docs/benchmarks.md with ``--write``.
"""
import argparse
import json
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


def schedule(epochs, decay, iters=None, init=None, lr=None):
    """tools/train.py flags of a run of ``epochs`` (``iters`` iterations each; None: the whole train
    split), the LR (``lr``; None: the config's) decayed at the epochs ``decay``, from the weights of
    ``init`` (a repository path) when named."""
    return (['--epochs', str(epochs)] + (['--max_iters_per_epoch', str(iters)] if iters else [])
            + (['--pretrained_model', init] if init else [])
            + ['--set'] + (['OPTIMIZATION.LR', str(lr)] if lr is not None else [])
            + ['OPTIMIZATION.DECAY_STEP_LIST', '[' + ','.join(str(d) for d in decay) + ']'])


@dataclass(frozen=True)
class Lever:
    tag: str                 # the run's --extra_tag
    sets: list               # --set pairs of training and evaluation (:func:`search_frame`)
    flags: list              # tools/train.py schedule flags (:func:`schedule`)
    iters_per_epoch: int     # iterations of 8 pairs per epoch (the learning curve's x axis)
    epochs: tuple = None     # the epochs evaluated (None: every checkpoint of the run)
    against: str = None      # the tag of the run it is paired against (None: the current recipe's file)
    eval_data: str = None    # the validation render (a DATA_PATH; None: the training render's, VAL_DATA)
    start_iters: int = 0     # iterations of the weights it starts from (the learning curve's x offset)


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


MAP_64 = ['DATA_CONFIG.DATA_PROCESSOR.MAX_NUMBER_OF_VOXELS.train', '4096',   # every pillar of a 64 x 64 map
          'DATA_CONFIG.DATA_PROCESSOR.MAX_NUMBER_OF_VOXELS.test', '4096']
CAR_PREVIOUS_BOX = search_frame(3.2, 1.6, 0.2, 'previous_box', 9.0)
CAR_RUN = 'output/kitti_replay_models/pillartrack_small_car/zref20k_zw9/ckpt/checkpoint_epoch_{}.pth'
CAR_INIT_EPOCH = 16   # the Car file shipped when the other classes' runs started
FINE_TUNE_EPOCHS = 4
# The Car levers measured as a fine-tune of the shipped weights: each is paired against the control
# ft4e, trained the same way without the lever (an equal budget, 1/5 of a run from scratch).
SEED7_VAL = 'data/kitti_replay_seed7/training'   # sequences 17-20 rendered with seed 7 (tools/make_replay.py)
EGO_DATA = REPO / 'data' / 'kitti_replay_ego' / 'training'   # tools/make_replay.py --ego_poses labels, 0-18
FINE_TUNE = schedule(FINE_TUNE_EPOCHS, (3,), 1000, init=CAR_RUN.format(CAR_INIT_EPOCH), lr=5e-05)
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
        "the paper's Car pillars (0.1 m, a 64 x 64 map), at zref5k_zw9's wall clock (2900 iterations of 0.5 s "
        'against 5000 of 0.29 s, one thread)':
            Lever('res01_eqtime', search_frame(3.2, 1.6, 0.1, 'previous_box', 9.0) + MAP_64,
                  schedule(10, (7, 9), 290), 290, (4, 10), against='zref5k_zw9'),
        f'control of the fine-tune levers: the 4x run\'s epoch {CAR_INIT_EPOCH}, {FINE_TUNE_EPOCHS} more epochs at '
        'LR 5e-5 (10x less after epoch 3)':
            Lever('ft4e', CAR_PREVIOUS_BOX, FINE_TUNE, 1000, against='zref20k_zw9', start_iters=CAR_INIT_EPOCH * 1000),
        'fine-tune: training pairs like the test situation (the search centre at the box 1 or 2 labelled frames '
        'earlier, P 0.9 / 0.1, +-0.1 m; far > 40 m and occluded frames drawn 2x as often)':
            Lever('ft4e_pairs', CAR_PREVIOUS_BOX + [
                'DATA_CONFIG.SEARCH_OFFSET_DRAW.MODE', 'displacement', 'DATA_CONFIG.HARD_CASE_WEIGHTS.FAR', '2.0',
                'DATA_CONFIG.HARD_CASE_WEIGHTS.OCCLUDED', '2.0'], FINE_TUNE, 1000, against='ft4e',
                start_iters=CAR_INIT_EPOCH * 1000),
        'fine-tune: render randomisation (tools/make_replay.py --randomise_render: sensor noise, beam dropout, '
        'intensity, scenery density and kind), validated on a plain render of another seed (7)':
            Lever('ft4e_rand', CAR_PREVIOUS_BOX + ['DATA_CONFIG.DATA_PATH', 'data/kitti_replay_rand/training'],
                  FINE_TUNE, 1000, against='ft4e', eval_data=SEED7_VAL, start_iters=CAR_INIT_EPOCH * 1000),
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
        f"KITTI's +-6.4 m area at the Car pillars (0.2 m, a 64 x 64 map; +-3.2 m centre jitter), from the Car "
        f"run's epoch {CAR_INIT_EPOCH}, 12 epochs (3000 iterations): the searches that came up empty":
            Lever('carinit12e_area64', search_frame(6.4, 3.2, 0.2, 'previous_box', 9.0) + MAP_64,
                  schedule(12, (9, 11), init=CAR_RUN.format(CAR_INIT_EPOCH)), 250, against='carinit12e'),
    }, shipped='carinit12e_area64'),
    'cyc': ClassLevers('Cyclist', 'e2a0cea', 'absolute z, z loss weight 1.5, 1920 iterations',
                       search_frame(1.6, 0.8, 0.1), {
        f"the Car recipe at the Cyclist grid (+-1.6 m at 0.1 m), from the Car run's epoch {CAR_INIT_EPOCH}, "
        '16 epochs (3072 iterations)':
            Lever('carinit16e', search_frame(1.6, 0.8, 0.1, 'previous_box', 9.0),
                  schedule(16, (12, 15), init=CAR_RUN.format(CAR_INIT_EPOCH)), 192),
    }, shipped='carinit16e'),
}


def evaluate(key, ckpt, sets, out_tag, rerun, oracle=(), eval_data=None):
    """Records of ``ckpt`` on the validation split of the render ``eval_data`` (a DATA_PATH; None: the
    one ``sets`` name, else the config's), evaluated unless its results.json exists, with the
    ``oracle`` runs of tools/test.py (the ground truth given to the tracker) when named."""
    name = f'epoch_{checkpoint_epoch(ckpt)}' if checkpoint_epoch(ckpt) is not None else Path(ckpt).stem
    name += f"_oracle_{'+'.join(oracle)}" if oracle else ''
    eval_tag = 'levers' if eval_data is None else f'levers_{Path(eval_data).parent.name}'
    path = RUNS / f'pillartrack_small_{key}' / out_tag / 'eval' / name / SPLIT / eval_tag / 'results.json'
    data = ['DATA_CONFIG.DATA_PATH', eval_data] if eval_data is not None else []
    args = ['--cfg_file', CLASSES[key].cfg(key), '--ckpt', str(ckpt), '--split', SPLIT, '--extra_tag', out_tag,
            '--eval_tag', eval_tag, '--batch_size', '8', *(['--oracle', *oracle] if oracle else []),
            '--set', *sets, *data]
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


def curve(key, lever, rerun, eval_data=None):
    """``{epoch: records}`` of the evaluated checkpoints of ``lever``'s run, on the render ``eval_data``
    (None: the lever's own validation render)."""
    ckpts = [c for c in list_checkpoints(RUNS / f'pillartrack_small_{key}' / lever.tag / 'ckpt')
             if lever.epochs is None or checkpoint_epoch(c) in lever.epochs]
    if not ckpts:
        raise FileNotFoundError(f'no checkpoint_epoch_N.pth of the {key} run {lever.tag!r}: train the lever first '
                                f'(the command is in {SECTION!r})')
    data = lever.eval_data if eval_data is None else eval_data
    return {checkpoint_epoch(c): evaluate(key, c, lever.sets, lever.tag, rerun, eval_data=data) for c in ckpts}


def reference(key, lever, baseline, rerun):
    """``(name, best records, last records)`` of what ``lever`` is paired against, on its validation render."""
    spec = CLASSES[key]
    if lever.against is None:
        records = baseline if lever.eval_data is None else evaluate(
            key, baseline_file(key), spec.baseline_sets, 'current_recipe', rerun, eval_data=lever.eval_data)
        return 'current recipe', records, records
    ref = next(lv for lv in spec.levers.values() if lv.tag == lever.against)
    per_epoch = curve(key, ref, rerun, eval_data=lever.eval_data or ref.eval_data)
    return ref.tag, per_epoch[best_epoch(per_epoch)], per_epoch[max(per_epoch)]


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
        start = CLASSES[key].levers[name].start_iters
        ax.plot([start + e * per for e in epochs], [success(per_epoch[e]) for e in epochs], marker='o',
                label=name[:70])
    ax.axhline(success(baseline), color='k', linestyle='--', label='current recipe (shipped file)')
    ax.set_xlabel('training iterations (8 pairs each)')
    ax.set_ylabel(f'validation Success (sequences 17-18, {CLASSES[key].label})')
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    figure_path(key).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(figure_path(key), dpi=110)
    plt.close(fig)


def render_name(eval_data):
    """The render folder of a validation DATA_PATH (None: the training render, data/kitti_replay)."""
    return 'kitti_replay' if eval_data is None else Path(eval_data).parent.name


def class_lines(key, curves, baseline, refs, oracles):
    """The subsection of class ``key``: each run against what it is paired with (``refs``: row name ->
    :func:`reference`), the Success per epoch, the oracle runs and the training commands."""
    spec = CLASSES[key]
    base_ci = bootstrap_interval(baseline)
    lines = [f'### {spec.label}', '',
             f'Validation split ({SPLIT}: sequences 17-18, {base_ci["tracklets"]} tracklets, {len(baseline)} frames). '
             f'Learning curves: `{figure_path(key).relative_to(REPO)}`.', '',
             '| run | validation render | epochs evaluated | best epoch | Success, best [95% CI] | Precision, best | '
             'paired against | best - it, Success [95% CI] | Success, last | last - it [95% CI] |',
             '|---|---|---:|---:|---:|---:|---|---:|---:|---:|',
             f'| current recipe: the shipped file of {spec.baseline_commit} ({spec.baseline_recipe}) | '
             f'{render_name(None)} | 1 | | {interval_text(success(baseline), base_ci["success"])} | '
             f'{precision_auc([r["distance"] for r in baseline]):.1f} | | | | |']
    for name, per_epoch in curves.items():
        best, last = best_epoch(per_epoch), max(per_epoch)
        ref_name, ref_best, ref_last = refs[name]
        d_best, d_last = paired_difference(per_epoch[best], ref_best), paired_difference(per_epoch[last], ref_last)
        ci = bootstrap_interval(per_epoch[best])
        lines.append(f'| {name} | {render_name(spec.levers[name].eval_data)} | {len(per_epoch)} | {best} | '
                     f'{interval_text(success(per_epoch[best]), ci["success"])} | '
                     f'{precision_auc([r["distance"] for r in per_epoch[best]]):.1f} | {ref_name} | '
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


def ego_poses_lines():
    """Why ego motion from the labels is no training lever here: the sequences of the ``--ego_poses
    labels`` render (its stamps) whose poses were found, the rest having fallen back to scenery fixed
    to the sensor."""
    stamps = sorted((EGO_DATA / 'replay').glob('*.json'))
    if not stamps:
        return ['', f'Ego motion from the labels: not measured ({EGO_DATA.relative_to(REPO)} is not rendered: '
                    'tools/make_replay.py --ego_poses labels --sequences 0 ... 18).']
    found = [p.stem for p in stamps if json.loads(p.read_text()).get('ego_poses_used') == 'labels']
    return ['', f'Ego motion from the labels (tools/make_replay.py --ego_poses labels, '
                f'`{EGO_DATA.relative_to(REPO)}`): poses found for {len(found)} of {len(stamps)} train and '
                f'validation sequences ({", ".join(found) or "none"}); the others have too few static vehicles '
                'in view (labels cover the camera\'s field only) and fall back to scenery fixed to the sensor, '
                'as today. A run on that render would differ from the control by those sequences\' scenery '
                'alone, and the validation sequences render as today, so it is not trained.']


def class_section(key, rerun):
    spec = CLASSES[key]
    baseline = evaluate(key, baseline_file(key), spec.baseline_sets, 'current_recipe', rerun)
    curves = {name: curve(key, lever, rerun) for name, lever in spec.levers.items()}
    refs = {name: reference(key, lever, baseline, rerun) for name, lever in spec.levers.items()}
    plot(key, curves, baseline)
    oracles = []
    if spec.oracles:
        name = next(n for n, lv in spec.levers.items() if lv.tag == spec.shipped)   # the run that ships
        lever, best = spec.levers[name], best_epoch(curves[name])
        ckpt = RUNS / f'pillartrack_small_{key}' / lever.tag / 'ckpt' / f'checkpoint_epoch_{best}.pth'
        oracles = oracle_lines(key, [('current recipe', baseline_file(key), spec.baseline_sets, 'current_recipe'),
                                     (f'the best run ({lever.tag}), epoch {best}', ckpt, lever.sets, lever.tag)],
                               rerun)
    return class_lines(key, curves, baseline, refs, oracles + (ego_poses_lines() if key == 'car' else []))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rerun', action='store_true', help='evaluate again even where results.json exists')
    parser.add_argument('--classes', nargs='+', default=list(CLASSES), choices=list(CLASSES))
    add_write_flag(parser)
    args = parser.parse_args(argv)
    lines = ['Paper protocol (search at the previous box, every tracklet). Each run\'s checkpoints are evaluated '
             'on the validation split; *best* is the run\'s best epoch by validation Success (the one it would '
             'ship), *last* its final epoch. Differences: paired by tracklet against the current recipe or against '
             'the run a row names (best epoch against best, last against last, on the row\'s validation render), 95% '
             'bootstrap intervals. Every run is listed, those that did not help too.', '']
    for key in args.classes:
        lines += class_section(key, args.rerun)
    lines.append(footer(f'data/kitti_replay (tools/make_replay.py, seed 0), split {SPLIT}'))
    publish(SECTION, '\n'.join(lines), args.write)


if __name__ == '__main__':
    run_main(main)
