"""TEST.FAST_PATH keys removed by issue 31 (no measured gain of their own): a config that still
sets one fails at load time, naming the key."""
import pytest
from easydict import EasyDict

from pcdet_sot.config import ConfigError, cfg_from_yaml_file
from pcdet_sot.inference.fast_path import FastPathOptions

REMOVED = ['KEEP_HEAP', 'BF16_MODULES', 'INT8_MODULES', 'ONE_OBJECT_ONE_THREAD', 'FLUSH_DENORMAL', 'INFERENCE_MODE']


@pytest.mark.parametrize('key', REMOVED)
def test_a_config_that_sets_a_removed_key_fails_naming_it(tmp_path, key):
    path = tmp_path / 'removed.yaml'
    path.write_text('_BASE_CONFIG_: cfgs/kitti_replay_models/pillartrack_small_car.yaml\n'
                    f'TEST:\n  FAST_PATH:\n    {key}: True\n')
    with pytest.raises(ConfigError, match=f'TEST.FAST_PATH.{key}: unknown key'):
        cfg_from_yaml_file(str(path), EasyDict())
    with pytest.raises(KeyError, match=key):
        FastPathOptions.from_config({'FAST_PATH': {key: True}})


@pytest.mark.parametrize('key, value', [('BF16', 'replaced by TEST.FAST_PATH.PRECISION bf16'),
                                        ('INT8', 'replaced by TEST.FAST_PATH.PRECISION int8'),
                                        ('ONEDNN_FUSION', 'folded into TEST.FAST_PATH.DENSE_ENGINE: torchscript')])
def test_a_replaced_key_fails_naming_what_replaced_it(tmp_path, key, value):
    path = tmp_path / 'replaced.yaml'
    path.write_text('_BASE_CONFIG_: cfgs/kitti_replay_models/pillartrack_small_car.yaml\n'
                    f'TEST:\n  FAST_PATH:\n    {key}: True\n')
    with pytest.raises(ConfigError, match=f'TEST.FAST_PATH.{key}: unknown key .*{value}'):
        cfg_from_yaml_file(str(path), EasyDict())
    with pytest.raises(KeyError, match=f'{key}: {value}'):
        FastPathOptions.from_config({'FAST_PATH': {key: True}})
