import textwrap

import pytest

from pcdet_sot import config as C


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


def test_base_config_resolves_relative_to_including_file(tmp_path, monkeypatch):
    write(tmp_path / 'a' / 'base.yaml', """
        DATA: {RANGE: [1, 2, 3], SUB: {X: 1, Y: 2}}
        LR: 0.1
    """)
    child = write(tmp_path / 'a' / 'models' / 'child.yaml', """
        _BASE_CONFIG_: ../base.yaml
        DATA: {SUB: {Y: 5}, RANGE: [9]}
        NEW: true
    """)
    monkeypatch.chdir(tmp_path)  # the working directory must not matter
    cfg = C.cfg_from_yaml_file(child, check=False)  # keys of no module: the layering alone
    assert cfg.DATA.SUB.X == 1 and cfg.DATA.SUB.Y == 5  # dicts merge
    assert cfg.DATA.RANGE == [9]                         # lists replace
    assert cfg.LR == 0.1 and cfg.NEW is True


def test_nested_base_config_and_cfgs_root_fallback(tmp_path, monkeypatch):
    root = tmp_path / 'cfgs'
    write(root / 'dataset_configs' / 'd.yaml', "PATH: x\nSIZE: [0.1, 0.1]\n")
    child = write(tmp_path / 'elsewhere' / 'm.yaml', """
        DATA_CONFIG:
          _BASE_CONFIG_: dataset_configs/d.yaml
          SIZE: [0.2, 0.2]
    """)
    monkeypatch.setattr(C, 'CFG_ROOT', root)
    cfg = C.cfg_from_yaml_file(child, check=False)
    assert cfg.DATA_CONFIG.PATH == 'x' and cfg.DATA_CONFIG.SIZE == [0.2, 0.2]


def test_missing_base_names_the_file(tmp_path):
    child = write(tmp_path / 'm.yaml', "_BASE_CONFIG_: nope/missing.yaml\n")
    with pytest.raises(C.ConfigError, match=r"missing\.yaml.*m\.yaml"):
        C.cfg_from_yaml_file(child)


def test_circular_base_is_reported(tmp_path):
    write(tmp_path / 'a.yaml', "_BASE_CONFIG_: b.yaml\n")
    write(tmp_path / 'b.yaml', "_BASE_CONFIG_: a.yaml\n")
    with pytest.raises(C.ConfigError, match='circular'):
        C.cfg_from_yaml_file(tmp_path / 'a.yaml')


def test_cfg_from_list_types_and_unknown_keys(tmp_path):
    cfg = C.cfg_from_yaml_file(write(tmp_path / 'c.yaml', """
        MODEL: {VFE: {NAME: PillarVFE, USE_NORM: true}, DEPTHS: [3, 1, 1, 1], LR: 0.001, K: 64}
    """), check=False)
    C.cfg_from_list(['MODEL.VFE.NAME', 'PyramidPillarVFE', 'MODEL.DEPTHS', '[3,4,6,3]',
                     'MODEL.LR', '1e-4', 'MODEL.K', '32', 'MODEL.VFE.USE_NORM', 'False'], cfg, check=False)
    assert cfg.MODEL.VFE.NAME == 'PyramidPillarVFE'
    assert cfg.MODEL.DEPTHS == [3, 4, 6, 3]
    assert cfg.MODEL.LR == pytest.approx(1e-4) and isinstance(cfg.MODEL.LR, float)
    assert cfg.MODEL.K == 32 and isinstance(cfg.MODEL.K, int)
    assert cfg.MODEL.VFE.USE_NORM is False
    C.cfg_from_list(['MODEL.DEPTHS', '2,1,1,1'], cfg, check=False)  # OpenPCDet's comma spelling
    assert cfg.MODEL.DEPTHS == [2, 1, 1, 1]
    with pytest.raises(C.ConfigError, match=r"unknown key 'DEPTH' under MODEL; valid keys: DEPTHS"):
        C.cfg_from_list(['MODEL.DEPTH', '[1]'], cfg)
    with pytest.raises(C.ConfigError, match='MODEL.K'):
        C.cfg_from_list(['MODEL.K', '[1, 2]'], cfg)
    with pytest.raises(C.ConfigError, match='MODEL.K'):
        C.cfg_from_list(['MODEL.K', '2.5'], cfg)
    with pytest.raises(C.ConfigError, match='odd number'):
        C.cfg_from_list(['MODEL.K'], cfg)


def test_experiment_names_follow_openpcdet(tmp_path, monkeypatch):
    root = tmp_path / 'cfgs'
    f = write(root / 'kitti_models' / 'pillartrack_car.yaml', "TEST: {MAX_TEMPLATES: 8}\n")
    monkeypatch.setattr(C, 'CFG_ROOT', root)
    cfg = C.cfg_from_yaml_file(f)
    C.set_experiment_names(cfg, f)
    assert cfg.TAG == 'pillartrack_car' and cfg.EXP_GROUP_PATH == 'kitti_models'


def test_global_cfg_has_root_dir():
    assert (C.cfg.ROOT_DIR / 'pcdet_sot' / 'config.py').is_file()


LOAD_WITHOUT_TORCH = """
import json, sys
from pcdet_sot.config import ConfigError, cfg_from_list, cfg_from_yaml_file, set_experiment_names
f = 'cfgs/kitti_models/pillartrack_car.yaml'
cfg = set_experiment_names(cfg_from_yaml_file(f), f)
cfg_from_list(['TEST.MOTION_MODEL', 'constant_velocity', 'MODEL.HEAD.NUM_PROPOSALS', '32'], cfg)
refused = []
for key, value in (('MODEL.VFE.NAME', 'NoSuchVFE'), ('MODEL.HEAD', '{"NAME": "SetPredictionHead", "HIDEN_DIM": 8}')):
    try:
        cfg_from_list([key, value], cfg_from_yaml_file(f))
    except ConfigError as err:
        refused.append(str(err))
print(json.dumps({'modules': sorted(sys.modules), 'refused': refused}))
"""


def test_configs_load_without_torch():
    """Input: a fresh interpreter loads the paper's Car config, names it and applies --set
    overrides, then two bad overrides (an unknown VFE NAME, an unknown HEAD key). Expected:
    neither torch nor pcdet_sot.tracking / pcdet_sot.inference / the modules are imported (the
    check reads pcdet_sot/builtin_config_keys.py), and both bad overrides are still refused with
    the valid names (it imported torch through tracking/builder.py's TEST_KEYS and the registries)."""
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, 'OMP_NUM_THREADS': '1'}
    out = subprocess.run([sys.executable, '-c', LOAD_WITHOUT_TORCH], cwd=C.ROOT_DIR, env=env, check=True,
                         capture_output=True, text=True).stdout
    result = json.loads(out.splitlines()[-1])
    pulled = [m for m in result['modules'] if m.split('.')[0] == 'torch'
              or m.startswith(('pcdet_sot.tracking', 'pcdet_sot.inference', 'pcdet_sot.models', 'pcdet_sot.datasets'))]
    assert pulled == []
    vfe, head = result['refused']
    assert "MODEL.VFE.NAME: unknown VFE 'NoSuchVFE'; registered VFE names: PillarVFE, PyramidPillarVFE" in vfe
    assert 'MODEL.HEAD.HIDEN_DIM: unknown key of HEAD SetPredictionHead' in head and 'did you mean HIDDEN_DIM' in head


def test_builtin_key_table_matches_the_declarations():
    """Input: the CONFIG_KEYS of every registered class, SOTDatasetTemplate's, TEST_KEYS and
    OPTIMIZATION_KEYS. Expected: pcdet_sot/builtin_config_keys.py is what
    ``python -m pcdet_sot.config_table`` writes from them (a key added to a class and not to the
    table would be refused when a config loads)."""
    from pcdet_sot import config_table

    assert config_table.TABLE_FILE.read_text() == config_table.render_builtin_table(), \
        'pcdet_sot/builtin_config_keys.py is out of date: run python -m pcdet_sot.config_table'
