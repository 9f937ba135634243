"""Stale generated data is refused wherever a dataset is built (tools/train.py, tools/test.py,
build_dataloader), not only by the demo (issue 15, item 9)."""
import json
import shutil

import pytest

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets import build_dataloader
from pcdet_sot.datasets import data_stamps
from pcdet_sot.datasets.data_stamps import StaleDataError, register_stamp_kind
from pcdet_sot.datasets.synthetic import GENERATOR_VERSION
from tiny_synthetic import make_tiny_dataset
from tool_utils import load_tool

train_tool, test_tool = load_tool('train'), load_tool('test')


@pytest.fixture(scope='module')
def made(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp('stale'))


@pytest.fixture
def tiny(made, tmp_path):
    """A fresh copy of the tiny synthetic dataset (sequences 0-1 train, 2 test) and its config."""
    data_dir, cfg_file = made
    root = data_dir.parent.parent
    shutil.copytree(root, tmp_path / 'copy', symlinks=True)
    copy_cfg = tmp_path / 'copy' / cfg_file.relative_to(root)
    copy_data = tmp_path / 'copy' / data_dir.relative_to(root)
    copy_cfg.write_text(copy_cfg.read_text().replace(str(data_dir), str(copy_data)))
    return copy_data, copy_cfg


def set_version(data_dir, seq, version):
    path = data_dir / 'synthetic' / f'{seq:04d}.json'
    stamp = json.loads(path.read_text())
    stamp['generator_version'] = version
    path.write_text(json.dumps(stamp))


@pytest.mark.fault('error')
def test_test_tool_refuses_an_older_generator_version(tiny, tmp_path):
    """Bad input: tools/test.py on a test split (sequence 2) stamped by generator version 1.
    Expected: StaleDataError naming the sequence, the stamp and both versions (today: numbers on
    data the current generator does not make); with the stamp current it runs."""
    data_dir, cfg_file = tiny
    set_version(data_dir, 2, 1)
    argv = ['--cfg_file', str(cfg_file), '--output_root', str(tmp_path / 'out'), '--tracker', 'previous']
    with pytest.raises(StaleDataError, match=rf'0002: .*0002\.json: generator_version 1, the current generator '
                                             rf'is version {GENERATOR_VERSION}'):
        test_tool.main(argv)
    set_version(data_dir, 2, GENERATOR_VERSION)
    assert 'previous' in test_tool.main(argv)


@pytest.mark.fault('error')
def test_train_tool_refuses_a_sequence_without_stamp(tiny, tmp_path):
    """Bad input: tools/train.py on a training split where sequence 1 has labels but no stamp
    (made before stamps, or an interrupted write). Expected: StaleDataError naming 0001 and the
    missing stamp, before any training."""
    data_dir, cfg_file = tiny
    (data_dir / 'synthetic' / '0001.json').unlink()
    with pytest.raises(StaleDataError, match=r'0001: .*0001\.txt has no stamp .*0001\.json'):
        train_tool.main(['--cfg_file', str(cfg_file), '--output_root', str(tmp_path / 'out'), '--epochs', '1',
                         '--max_iters_per_epoch', '1', '--workers', '0'])


def test_a_folder_without_stamps_is_not_checked(tiny):
    """Input: the same sequences with the whole stamp folder removed (as real KITTI has none).
    Expected: the dataset builds (nothing to check against)."""
    data_dir, cfg_file = tiny
    shutil.rmtree(data_dir / 'synthetic')
    cfg = cfg_from_yaml_file(cfg_file)
    dataset, _, _ = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False)
    assert len(dataset) > 0


def test_a_new_stamp_kind_plugs_in(tiny, monkeypatch):
    """Bad input: a second generator's stamps (``DATA_PATH/my_sim/SSSS.json``) whose own check
    rejects sequence 0. Expected: once registered with register_stamp_kind, build_dataloader
    refuses it, naming the stamp and the reason."""
    data_dir, cfg_file = tiny
    monkeypatch.setattr(data_stamps, 'STAMP_KINDS', dict(data_stamps.STAMP_KINDS))
    (data_dir / 'my_sim').mkdir()
    for seq, version in ((0, 'r1'), (1, 'r2')):
        (data_dir / 'my_sim' / f'{seq:04d}.json').write_text(json.dumps({'replay_version': version}))
    register_stamp_kind('my_sim', lambda stamp, label_file: None if stamp['replay_version'] == 'r2'
                        else 'replay made by r1')
    cfg = cfg_from_yaml_file(cfg_file)
    with pytest.raises(StaleDataError, match=r'0000: .*my_sim/0000\.json: replay made by r1'):
        build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=True)


@pytest.mark.fault('error')
def test_the_kitti_replay_stamps_are_checked(tiny):
    """Bad input: a KITTI replay folder (stamps in ``DATA_PATH/replay/``) whose label file of
    sequence 1 was edited after its scans were rendered, then one stamped by replay version 0.
    Expected: StaleDataError naming the sequence and the reason; with current stamps it builds."""
    import hashlib

    from pcdet_sot.datasets.synthetic.replay import REPLAY_VERSION, replay_lidar_spec, replay_stamp_contents

    data_dir, cfg_file = tiny
    shutil.rmtree(data_dir / 'synthetic')
    (data_dir / 'replay').mkdir()

    def stamp(seq, **changes):
        label = (data_dir / 'label_02' / f'{seq:04d}.txt').read_bytes()
        contents = dict(replay_stamp_contents(0, 16, replay_lidar_spec(), hashlib.sha256(label).hexdigest()), **changes)
        (data_dir / 'replay' / f'{seq:04d}.json').write_text(json.dumps(contents))
    for seq in (0, 1, 2):
        stamp(seq)
    cfg = cfg_from_yaml_file(cfg_file)
    build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=True)
    label = data_dir / 'label_02' / '0001.txt'
    label.write_text(label.read_text().replace(' Car ', ' Van ', 1))
    with pytest.raises(StaleDataError, match=r'0001: .*0001\.txt changed since its scans were rendered'):
        build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=True)
    stamp(1)
    stamp(0, replay_version=0)
    with pytest.raises(StaleDataError, match=rf'0000: .*replay_version 0 \(current: {REPLAY_VERSION}\)'):
        build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=True)

