"""What the command-line tools share: the default path of the shared real data, how a tool's
``main`` reports a user's mistake, and loading one tool from another (or from the tests).

    from tool_utils import KITTI_TRAINING, run_main
    if __name__ == '__main__':
        run_main(main)
"""
import importlib.util
import os
import sys
from pathlib import Path

from pcdet_sot.config import ROOT_DIR

TOOLS_DIR = Path(__file__).resolve().parent

# the real KITTI labels / calib / scan next to the repository (PCDET_SOT_SHARED_DATA: elsewhere)
SHARED_DATA = Path(os.environ.get('PCDET_SOT_SHARED_DATA', ROOT_DIR.parent / 'shared' / 'data'))
KITTI_TRAINING = SHARED_DATA / 'kitti_tracking' / 'training'

DEBUG_FLAG, DEBUG_ENV = '--debug', 'PCDET_SOT_DEBUG'
HELP_FLAGS = ('-h', '--help')
# what run_main adds under every tool's --help (the flag is handled here, before the tool parses)
DEBUG_HELP = (f'\noptions of every tool (tools/tool_utils.py):\n  {DEBUG_FLAG:<22}on an error, show its traceback '
              f'instead of one line (or set {DEBUG_ENV}=1)')
# what a bad path, config key or value raises; anything else is a bug and keeps its traceback
USER_ERRORS = (OSError, KeyError, ValueError, RuntimeError)


def error_message(err):
    """The message of ``err`` (a KeyError's without the quotes ``str`` adds)."""
    if isinstance(err, KeyError) and len(err.args) == 1:
        return str(err.args[0])
    return str(err)


def run_main(main, argv=None):
    """Run ``main()``; a :data:`USER_ERRORS` exception prints ``error: <message>`` to stderr
    and exits with status 1. With ``--debug`` on the command line (removed before ``main``
    parses it) or ``PCDET_SOT_DEBUG=1`` the exception propagates with its traceback. ``--help``
    lists ``--debug`` under the tool's own options (:data:`DEBUG_HELP`)."""
    argv = sys.argv if argv is None else argv
    debug = os.environ.get(DEBUG_ENV, '') not in ('', '0')
    if DEBUG_FLAG in argv[1:]:
        argv.remove(DEBUG_FLAG)
        debug = True
    try:
        return main()
    except SystemExit as done:   # argparse exits 0 after printing --help
        if done.code in (0, None) and any(a in HELP_FLAGS for a in argv[1:]):
            print(DEBUG_HELP)
        raise
    except USER_ERRORS as err:
        if debug:
            raise
        print(f'error: {error_message(err)}\n(run with {DEBUG_FLAG} or {DEBUG_ENV}=1 for the traceback)',
              file=sys.stderr)
        sys.exit(1)


def set_last(argv, flag='--set'):
    """``argv`` with its ``--set KEY VALUE ...`` pairs moved to the end, so that a flag after them
    (``--set A b --max_tracklets 2``) is the tool's again: the pairs end at the first key that is a
    ``--flag`` (a value may start with '-': ``--set X -1``). For the tools whose ``--set`` takes the
    rest of the command line (``nargs=argparse.REMAINDER``)."""
    argv = list(argv)
    if flag not in argv:
        return argv
    start = argv.index(flag)
    end = start + 1
    while end < len(argv) and not argv[end].startswith('--'):
        end += 2
    end = min(end, len(argv))
    return argv[:start] + argv[end:] + argv[start:end]


def parse_tool_args(parser, argv=None):
    """``parser.parse_args`` of ``argv`` (default ``sys.argv[1:]``), its ``--set`` pairs first
    moved last (:func:`set_last`)."""
    return parser.parse_args(set_last(sys.argv[1:] if argv is None else argv))


def load_tool(name):
    """The module of ``tools/<name>.py`` (``name`` may name a folder: ``bench/bench_speed``; a fresh
    module per call; its ``main`` is not run). The tool's folder goes on ``sys.path`` first, as when
    it is run, so that it imports its neighbours (``bench_report`` beside a benchmark)."""
    path = TOOLS_DIR / f'{name}.py'
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(f"pcdet_sot_tools_{name.replace('/', '_')}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def missing_data_hint(cfg_file, data_config, mode, split=None):
    """What to run when the data that ``cfg_file`` reads in ``mode`` ('train' / 'test') is absent:
    the split ``split`` (a name of ``DATA_CONFIG.SPLITS``; default the mode's ``DATA_SPLIT``)."""
    path = Path(str(data_config.get('DATA_PATH', '')))
    if 'synthetic' in path.as_posix():
        out = path.parent if path.name == 'training' else path
        split = split or data_config.get('DATA_SPLIT', {}).get(mode, mode)
        # make_synthetic.py --modes M makes the split DATA_SPLIT[M]: the one that holds `split`
        modes = [m for m in ('train', 'test') if data_config.get('DATA_SPLIT', {}).get(m) == split]
        if modes:
            return (f'the synthetic data is made by: python tools/make_synthetic.py --out {out} '
                    f'--cfg_file {cfg_file} --modes {modes[0]}')
        sequences = list(data_config.get('SPLITS', {}).get(split, []))
        return (f"split '{split}' (sequences {sequences}) is neither the config's train nor its test split, so "
                f"make_synthetic.py --modes makes none of it; every sequence is made by: python "
                f"tools/make_synthetic.py --out {out} --sequences 21 --frames 100 (add --overwrite where some exist)")
    return (f'DATA_CONFIG.DATA_PATH is {path}: put the dataset there or pass --set DATA_CONFIG.DATA_PATH DIR')


def build_dataloader_or_hint(cfg_file, data_config, mode, **kwargs):
    """``pcdet_sot.datasets.build_dataloader``; a missing data file names the command that makes it."""
    from pcdet_sot.datasets import build_dataloader

    try:
        return build_dataloader(data_config, training=mode == 'train', **kwargs)
    except FileNotFoundError as err:
        hint = missing_data_hint(cfg_file, data_config, mode, kwargs.get('split'))
        raise FileNotFoundError(f'{error_message(err)}; {hint}') from err
