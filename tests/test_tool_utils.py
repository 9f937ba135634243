"""What the tools share (tools/tool_utils.py): user mistakes print one line, a debug flag
shows the traceback."""
import subprocess
import sys

import pytest

from tool_utils import (DEBUG_ENV, DEBUG_FLAG, KITTI_TRAINING, SHARED_DATA, TOOLS_DIR, error_message, load_tool,
                        run_main)


def _fails(err):
    def main():
        raise err
    return main


@pytest.mark.parametrize('err, message', [(KeyError("config has no key 'FOO'"), "config has no key 'FOO'"),
                                          (FileNotFoundError('label file missing: /x/0000.txt'),
                                           'label file missing: /x/0000.txt'),
                                          (ValueError('bad --set value'), 'bad --set value')])
def test_a_user_mistake_prints_the_message_alone(err, message, capsys, monkeypatch):
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    with pytest.raises(SystemExit) as exit_info:
        run_main(_fails(err), argv=['tool.py'])
    assert exit_info.value.code == 1
    err_text = capsys.readouterr().err
    assert err_text.splitlines()[0] == f'error: {message}' and 'Traceback' not in err_text
    assert error_message(err) == message


def test_debug_flag_or_variable_keeps_the_traceback(monkeypatch):
    argv = ['tool.py', DEBUG_FLAG, '--cfg_file', 'x.yaml']
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    with pytest.raises(KeyError):
        run_main(_fails(KeyError('k')), argv=argv)
    assert argv == ['tool.py', '--cfg_file', 'x.yaml']  # the flag is not left for argparse
    monkeypatch.setenv(DEBUG_ENV, '1')
    with pytest.raises(ValueError):
        run_main(_fails(ValueError('v')), argv=['tool.py'])


def test_a_bug_keeps_its_traceback(monkeypatch):
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    with pytest.raises(TypeError):
        run_main(_fails(TypeError('a bug, not a user mistake')), argv=['tool.py'])


def test_a_tool_run_with_a_bad_path_prints_one_line(tmp_path):
    out = subprocess.run([sys.executable, str(TOOLS_DIR / 'export_weights.py'), '--ckpt', str(tmp_path / 'none.pth'),
                          '--out', str(tmp_path / 'w.pth')], capture_output=True, text=True)
    assert out.returncode == 1 and 'Traceback' not in out.stderr
    assert out.stderr.startswith('error: ') and 'none.pth' in out.stderr.splitlines()[0]


def test_one_shared_data_path():
    assert KITTI_TRAINING == SHARED_DATA / 'kitti_tracking' / 'training'


def test_train_on_absent_synthetic_data_names_the_command_that_makes_it(tmp_path):
    data = tmp_path / 'synthetic_kitti' / 'training'
    cfg_file = 'cfgs/synthetic_models/pillartrack_small_car.yaml'
    out = subprocess.run([sys.executable, str(TOOLS_DIR / 'train.py'), '--cfg_file', cfg_file,
                          '--output_root', str(tmp_path / 'out'), '--set', 'DATA_CONFIG.DATA_PATH', str(data)],
                         capture_output=True, text=True, cwd=TOOLS_DIR.parent)
    assert out.returncode == 1 and 'Traceback' not in out.stderr, out.stderr
    first = out.stderr.splitlines()[0]
    assert first.startswith('error: ') and str(data) in first and (
        f'python tools/make_synthetic.py --out {data.parent} --cfg_file {cfg_file} --modes train') in first


def test_make_synthetic_for_a_config_makes_only_its_split(tmp_path):
    tool = load_tool('make_synthetic')
    made = tool.main(['--out', str(tmp_path), '--cfg_file', 'cfgs/synthetic_models/pillartrack_small_car.yaml',
                      '--modes', 'test', '--frames', '1'])
    assert made['sequences'] == tool.split_sequences('cfgs/synthetic_models/pillartrack_small_car.yaml', 'test')
    written = sorted(p.name for p in (tmp_path / 'training' / 'label_02').iterdir())
    assert written == [f'{s:04d}.txt' for s in made['sequences']]


def test_test_py_on_an_absent_split_names_the_command_that_makes_that_split(tmp_path, capsys):
    """--split train of tools/test.py reads the train sequences: the hint is --modes train (--modes
    test makes the test split, the user loops); a split no mode makes gets the command that makes
    every sequence."""
    from pcdet_sot.config import cfg_from_yaml_file
    from tool_utils import missing_data_hint

    data = tmp_path / 'synthetic_kitti' / 'training'
    cfg_file = 'cfgs/synthetic_models/pillartrack_small_car.yaml'
    with pytest.raises(FileNotFoundError) as err:
        load_tool('test').main(['--cfg_file', cfg_file, '--tracker', 'previous', '--split', 'train',
                                '--output_root', str(tmp_path / 'out'), '--set', 'DATA_CONFIG.DATA_PATH', str(data)])
    assert str(err.value).endswith(f'python tools/make_synthetic.py --out {data.parent} --cfg_file {cfg_file} '
                                   f'--modes train'), err.value
    data_config = cfg_from_yaml_file(cfg_file).DATA_CONFIG
    data_config.DATA_PATH = str(data)
    assert missing_data_hint(cfg_file, data_config, 'test').endswith('--modes test')
    val = missing_data_hint(cfg_file, data_config, 'test', split='val')
    assert "split 'val' (sequences [17, 18])" in val and '--sequences 21 --frames 100' in val


def test_set_stops_at_the_next_flag_and_a_swallowed_flag_is_named(tmp_path):
    """`--set A b --max_tracklets 2` read --max_tracklets as a key (argparse.REMAINDER): the tools
    move the --set pairs last; a tool that does not (train.py) gets an error saying --set goes last."""
    from pcdet_sot.config import ConfigError, cfg_from_list, cfg_from_yaml_file
    from tool_utils import set_last

    assert set_last(['--a', '1', '--set', 'K', '-1', 'L', 'x', '--b', '2']) == ['--a', '1', '--b', '2', '--set', 'K',
                                                                              '-1', 'L', 'x']
    assert set_last(['--set', 'K', 'v']) == ['--set', 'K', 'v'] and set_last(['--b']) == ['--b']
    args, cfg = load_tool('test').parse_config(['--cfg_file', 'cfgs/synthetic_models/pillartrack_small_car.yaml',
                                               '--tracker', 'previous', '--set', 'TEST.MAX_TEMPLATES', '3',
                                               'TEST.MOTION_MODEL', 'none', '--max_tracklets', '2', '--batch_size', '4'])
    assert args.max_tracklets == 2 and args.batch_size == 4
    assert cfg.TEST.MAX_TEMPLATES == 3 and cfg.TEST.MOTION_MODEL == 'none'
    cfg = cfg_from_yaml_file('cfgs/synthetic_models/pillartrack_small_car.yaml')
    with pytest.raises(ConfigError, match='--max_tracklets is a command-line flag.*put --set last'):
        cfg_from_list(['TEST.MAX_TEMPLATES', '3', '--max_tracklets', '2'], cfg)


RUN_MAIN_TOOLS = sorted(p.relative_to(TOOLS_DIR).with_suffix('').as_posix() for p in TOOLS_DIR.rglob('*.py')
                        if p.stem != 'tool_utils' and 'run_main(main)' in p.read_text())


@pytest.mark.parametrize('tool', RUN_MAIN_TOOLS)
def test_every_tool_help_lists_debug_and_cites_nothing_absent(tool, capsys, monkeypatch):
    """Every error message says 'run with --debug': --help says it too; no help cites a document
    the repository does not hold (test.py's cited a SPEC)."""
    try:
        module = load_tool(tool)   # imports resolve; main() is not run
    except ImportError as err:     # an optional extra (nuscenes-devkit) that is not installed
        pytest.skip(f'{tool}: {err}')
    monkeypatch.setattr(sys, 'argv', [f'{tool}.py', '--help'])
    with pytest.raises(SystemExit) as done:
        run_main(module.main)
    out = capsys.readouterr().out
    assert done.value.code == 0 and out.startswith('usage:')
    assert f'{DEBUG_FLAG}  ' in out and f'{DEBUG_ENV}=1' in out and 'traceback' in out
    assert 'SPEC' not in out


def test_train_help_states_the_workers_default_of_a_2_core_machine(monkeypatch, capsys):
    from pcdet_sot.utils import threads

    monkeypatch.setattr(threads, 'available_cores', lambda: 2)
    with pytest.raises(SystemExit):
        load_tool('train').parse_config(['--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert f'{threads.default_workers()} on a 2-core machine, here {threads.default_workers()}' in text
