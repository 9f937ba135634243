"""Config files are checked like --set (issue 15, item 3): keys no module reads, values of the
wrong type and duplicate keys are errors naming the file and the key; every shipped config passes."""
import logging
import textwrap
from pathlib import Path

import pytest
import yaml

from pcdet_sot import config as C
from pcdet_sot.config import ConfigError, cfg_from_list, cfg_from_yaml_file
from pcdet_sot.registry import get_family, register

CFG = C.ROOT_DIR / 'cfgs'
CAR = CFG / 'synthetic_models' / 'pillartrack_small_car.yaml'


def write(path, text):
    path.write_text(textwrap.dedent(text))
    return path


def child_of(tmp_path, text, base=CAR):
    return write(tmp_path / 'child.yaml', f'_BASE_CONFIG_: {base}\n' + textwrap.dedent(text))


@pytest.mark.parametrize('section, key, valid', [('MODEL:\n  HEAD:', 'NUM_PROPOSAL', 'NUM_PROPOSALS'),
                                                 ('TEST:', 'MOTON_MODEL', 'MOTION_MODEL'),
                                                 ('DATA_CONFIG:\n  DATA_PROCESSOR:', 'VOXEL_SIZES', 'VOXEL_SIZE'),
                                                 ('OPTIMIZATION:', 'LR_DECAI', 'LR_DECAY')])
@pytest.mark.fault('error')
def test_misspelled_key_names_file_key_and_closest(tmp_path, section, key, valid):
    """Bad input: a misspelled key in a model config file (MODEL.HEAD.NUM_PROPOSAL, TEST.MOTON_MODEL, ...).
    Expected: ConfigError naming the file, the dotted key and the closest valid key (today:
    silently ignored, the run uses the default)."""
    indent = '    ' if '\n' in section else '  '
    f = child_of(tmp_path, f'{section}\n{indent}{key}: 16\n')
    path = section.replace(':\n  ', '.').rstrip(':') + '.' + key
    with pytest.raises(ConfigError, match=rf'{f}: {path}: unknown key .*did you mean {valid}\?'):
        cfg_from_yaml_file(f)


@pytest.mark.fault('error')
def test_key_in_a_base_file_names_that_file(tmp_path):
    """Bad input: a misspelled key in a base file two layers down (a MODEL section fragment).
    Expected: the error names the base file, not the config the user passed."""
    base = write(tmp_path / 'model_part.yaml', 'HEAD:\n  HIDEN_DIM: 32\n')
    f = child_of(tmp_path, f'MODEL:\n  _BASE_CONFIG_: {base}\n')
    with pytest.raises(ConfigError, match=rf'{base}: MODEL.HEAD.HIDEN_DIM: unknown key .*did you mean HIDDEN_DIM'):
        cfg_from_yaml_file(f)


@pytest.mark.parametrize('value, got', [('16.7', r'16\.7 \(float\)'), ('sixteen', r"'sixteen' \(str\)"),
                                        ('true', r'True \(bool\)'), ('[16]', r'\[16\] \(list\)')])
@pytest.mark.fault('error')
def test_wrong_type_names_key_and_expected_type(tmp_path, value, got):
    """Bad input: NUM_PROPOSALS 16.7, 'sixteen', true or [16] in a YAML file.
    Expected: ConfigError naming the key and "expected an int" (today: 16.7 becomes 16, 'sixteen'
    fails deep inside the head without naming the key)."""
    f = child_of(tmp_path, f'MODEL:\n  HEAD:\n    NUM_PROPOSALS: {value}\n')
    with pytest.raises(ConfigError, match=rf'MODEL.HEAD.NUM_PROPOSALS: expected an int, got {got}'):
        cfg_from_yaml_file(f)


@pytest.mark.fault('error')
def test_yaml_exponent_without_dot_gets_a_hint(tmp_path):
    """Bad input: LR: 1e-4 (YAML 1.1 reads it as the string '1e-4').
    Expected: ConfigError saying a float was expected and how to write it."""
    f = child_of(tmp_path, 'OPTIMIZATION:\n  LR: 1e-4\n')
    with pytest.raises(ConfigError, match=r"OPTIMIZATION.LR: expected a float, got '1e-4' .*write 1.0e-4"):
        cfg_from_yaml_file(f)


@pytest.mark.fault('error')
def test_duplicate_yaml_key_is_an_error(tmp_path):
    """Bad input: NUM_PROPOSALS given twice in one HEAD mapping (lines 4 and 5).
    Expected: ConfigError naming the file, line 5, the key and the first line (today: the last wins)."""
    f = child_of(tmp_path, 'MODEL:\n  HEAD:\n    NUM_PROPOSALS: 16\n    NUM_PROPOSALS: 32\n')
    with pytest.raises(ConfigError, match=rf"{f}, line 5: duplicate key 'NUM_PROPOSALS' \(first given at line 4\)"):
        cfg_from_yaml_file(f)


@pytest.mark.fault('error')
def test_set_values_are_checked_against_the_declared_type():
    """Bad input: --set TEST.ONNX_FILE 3 (the shipped value is null, so the old value gives no
    type) and --set MODEL.VFE.NAME NoSuchVFE. Expected: ConfigError naming the key, --set, and the
    expected type or the registered names."""
    cfg = cfg_from_yaml_file(CAR)
    with pytest.raises(ConfigError, match=r'--set: TEST.ONNX_FILE: expected a string or null, got 3'):
        cfg_from_list(['TEST.ONNX_FILE', '3'], cfg)
    cfg = cfg_from_yaml_file(CAR)
    with pytest.raises(ConfigError, match=r"--set: MODEL.VFE.NAME: unknown VFE 'NoSuchVFE'; registered VFE "
                                          r"names: .*PillarVFE, PyramidPillarVFE"):
        cfg_from_list(['MODEL.VFE.NAME', 'NoSuchVFE'], cfg)


@pytest.mark.fault('fallback')
def test_a_key_of_the_replaced_module_is_logged_as_ignored(caplog):
    """Input: --set MODEL.VFE.NAME PillarVFE on a PyramidPillarVFE config (BITS stays).
    Expected: no error (BITS is a real key, of PyramidPillarVFE), a warning that PillarVFE ignores it."""
    cfg = cfg_from_yaml_file(CAR)
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.config_schema'):
        cfg_from_list(['MODEL.VFE.NAME', 'PillarVFE'], cfg)
    assert any('MODEL.VFE.BITS is read by PyramidPillarVFE, not by VFE PillarVFE: ignored' in r.message
               for r in caplog.records)


def _section_fragments():
    """Files included as one section (``MODEL: {_BASE_CONFIG_: x}``): checked inside the configs that include them."""
    fragments = {}
    for f in CFG.rglob('*.yaml'):
        for section, body in (yaml.safe_load(f.read_text()) or {}).items():
            if isinstance(body, dict) and '_BASE_CONFIG_' in body and section != 'DATA_CONFIG':
                fragments.setdefault(C.resolve_config_path(body['_BASE_CONFIG_'], f), []).append(f)
    return fragments


def test_every_shipped_config_passes(caplog):
    """Input: every YAML file under cfgs/ (model and dataset configs; section fragments through
    the configs that include them). Expected: no error; the only warning is the release config's
    BITS (it switches the paper's PyramidPillarVFE back to PillarVFE)."""
    fragments = _section_fragments()
    files = sorted(CFG.rglob('*.yaml'))
    assert len(files) > 30
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.config_schema'):
        for f in files:
            if f.resolve() in fragments:
                continue
            cfg_from_yaml_file(f)
    warned = sorted({Path(r.message.split(':')[0]).name for r in caplog.records})
    assert warned == ['pillartrack_base.yaml'] and all('MODEL.VFE.BITS' in r.message for r in caplog.records)
    for fragment, users in fragments.items():
        cfg_from_yaml_file(users[0])  # the including configs pass, so the fragment's keys are valid
        assert fragment.is_file()


@pytest.fixture
def plugin_vfes():
    """Two outside VFE classes registered for the test and removed afterwards."""
    import torch.nn as nn

    class DeclaredVFE(nn.Module):
        CONFIG_KEYS = {'NUM_FILTERS': [int], 'MOMENTUM': float}

        def __init__(self, model_cfg, num_point_features, **kwargs):
            super().__init__()
            self.out = int(model_cfg.NUM_FILTERS[-1])

        def get_output_feature_dim(self):
            return self.out

    class UndeclaredVFE(DeclaredVFE.__base__):
        pass

    table = get_family('VFE')
    register('VFE', 'DeclaredVFE', DeclaredVFE)
    register('VFE', 'UndeclaredVFE', UndeclaredVFE)
    register('VFE', 'KeysGivenVFE', type('KeysGivenVFE', (nn.Module,), {}), config_keys={'NUM_FILTERS': [int]})
    yield
    for name in ('DeclaredVFE', 'UndeclaredVFE', 'KeysGivenVFE'):
        table.pop(name)


def test_plugin_modules_declare_their_keys(tmp_path, plugin_vfes, caplog):
    """Input: outside VFEs: one declaring CONFIG_KEYS, one given config_keys at register(), one
    declaring nothing. Expected: the declared keys pass and a misspelling of them is an error
    naming the closest one; a section of an undeclared module is not checked, with a warning."""
    def vfe(name, extra=''):
        return child_of(tmp_path, f'MODEL:\n  VFE:\n    NAME: {name}\n    NUM_FILTERS: [32]\n{extra}')
    cfg = cfg_from_yaml_file(vfe('DeclaredVFE', '    MOMENTUM: 0.1\n'))
    assert cfg.MODEL.VFE.MOMENTUM == 0.1
    with pytest.raises(ConfigError, match=r'MODEL.VFE.MOMENTOM: unknown key of VFE DeclaredVFE .*did you mean MOMENTUM'):
        cfg_from_yaml_file(vfe('DeclaredVFE', '    MOMENTOM: 0.1\n'))
    with pytest.raises(ConfigError, match=r'MODEL.VFE.NUM_FILTER: unknown key of VFE KeysGivenVFE'):
        cfg_from_yaml_file(vfe('KeysGivenVFE', '    NUM_FILTER: [3]\n'))
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.config_schema'):
        cfg_from_yaml_file(vfe('UndeclaredVFE', '    ANYTHING: 1\n'))
    assert any('VFE UndeclaredVFE declares no CONFIG_KEYS' in r.message for r in caplog.records)



@pytest.mark.fault('error')
def test_an_unknown_motion_model_is_refused_when_the_config_loads(tmp_path):
    """Bad input: TEST.MOTION_MODEL constant_velocty (a typo), in a file or by --set.
    Expected: ConfigError naming the file, the key, the valid names and the closest, before
    tools/test.py loads any data or checkpoint (it was refused only after both had loaded)."""
    from tool_utils import load_tool

    f = child_of(tmp_path, 'TEST:\n  MOTION_MODEL: constant_velocty\n')
    with pytest.raises(ConfigError, match=rf"{f}: TEST.MOTION_MODEL: expected one of 'none', 'constant_velocity', got "
                                          r"'constant_velocty' .*did you mean 'constant_velocity'"):
        cfg_from_yaml_file(f)
    for key, value in (('TEST.MOTION_MODEL', 'kalman'), ('TEST.TEMPLATE_MODE', 'last'), ('TEST.BACKEND', 'tensorrt')):
        with pytest.raises(ConfigError, match=rf"--set: {key}: expected one of .* got '{value}'"):
            # no data at DATA_PATH and no checkpoint file: the config is refused before either is read
            load_tool('test').main(['--cfg_file', str(CAR), '--ckpt', str(tmp_path / 'absent.pth'), '--output_root',
                                    str(tmp_path / 'out'), '--set', 'DATA_CONFIG.DATA_PATH', str(tmp_path / 'none'),
                                    key, value])
