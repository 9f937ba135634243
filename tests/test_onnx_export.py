"""ONNX export (tools/export_onnx.py) and the ONNX Runtime tracker backend."""
import io
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip('onnx')
pytest.importorskip('onnxruntime')

from pcdet_sot import build_tracker  # noqa: E402
from pcdet_sot.config import cfg_from_yaml_file  # noqa: E402
from pcdet_sot.inference import build_runner  # noqa: E402
from pcdet_sot.inference.onnx_export import default_pillar_budget, export_onnx, pad_branch  # noqa: E402
from pcdet_sot.inference.parity import randomize_untrained_layers  # noqa: E402
from pcdet_sot.tracking.builder import build_model  # noqa: E402
from pcdet_sot.utils.checkpoint import checkpoint_state, save_checkpoint  # noqa: E402
from tool_utils import load_tool  # noqa: E402

SMALL = 'cfgs/synthetic_models/pillartrack_small_car.yaml'


def _tool():
    return load_tool('export_onnx')


@pytest.fixture(scope='module')
def exported(tmp_path_factory, kitti_root):
    """A random small PillarTrack (output layers randomized) saved as a checkpoint and exported
    by tools/export_onnx.py, with the tool's parity check on the real scan."""
    tmp = tmp_path_factory.mktemp('onnx')
    torch.manual_seed(0)
    model = randomize_untrained_layers(build_model(cfg_from_yaml_file(SMALL), None, torch.device('cpu')), seed=3)
    with torch.no_grad():  # no foreground prior: some queries win, so the tracker moves the box
        model.head.dec_cls.bias.zero_()
    ckpt = tmp / 'small.pth'
    save_checkpoint(checkpoint_state(model), ckpt)
    out = tmp / 'small.onnx'
    result = _tool().main(['--cfg_file', SMALL, '--ckpt', str(ckpt), '--output', str(out), '--samples', '6',
                           '--root', str(kitti_root)])
    return dict(result, ckpt=ckpt, onnx=out, model=model)


def test_parity_on_the_real_scan(exported):
    assert exported['source'].startswith('KITTI') and Path(exported['onnx']).is_file()
    assert exported['pillar_budget'] == 1024  # min(MAX_NUMBER_OF_VOXELS 1024, 32 x 32 cells)
    parity = exported['parity']
    assert parity['centre'] < 1e-3 and parity['heading'] < 1e-3 and parity['score'] < 1e-4, parity
    assert parity['foreground_agree'] == 1.0


def test_the_tool_fails_when_parity_is_not_met(exported, kitti_root, tmp_path):
    with pytest.raises(SystemExit, match='ONNX parity failed'):
        _tool().main(['--cfg_file', SMALL, '--ckpt', str(exported['ckpt']), '--output', str(tmp_path / 'x.onnx'),
                      '--samples', '2', '--root', str(kitti_root), '--tol', '0'])


def _scans(points, frames=5):
    shift = np.array([0.12, -0.08, 0.0, 0.0], np.float32)
    return [points + k * shift for k in range(1, frames + 1)]


def test_onnx_tracker_gives_the_torch_boxes(exported, kitti_root):
    from pcdet_sot.datasets.kitti import read_calib, read_tracking_labels, read_velodyne

    points = read_velodyne(kitti_root / 'velodyne' / '0000' / '000000.bin')
    calib = read_calib(kitti_root / 'calib' / '0000.txt')
    labels = [lab for lab in read_tracking_labels(kitti_root / 'label_02' / '0000.txt', calib) if lab.frame == 0]
    box = next(lab.box_lidar for lab in labels if lab.type == 'Van')
    trackers = {'torch': build_tracker(SMALL, exported['ckpt'], device='cpu'),
                'onnx file': build_tracker(SMALL, exported['ckpt'], device='cpu',
                                           set_cfgs=['TEST.BACKEND', 'onnx', 'TEST.ONNX_FILE', str(exported['onnx'])]),
                'onnx in memory': build_tracker(SMALL, exported['ckpt'], device='cpu', backend='onnx')}
    assert type(trackers['onnx file'].runner).__name__ == 'OnnxRunner'
    runs = {}
    for name, tracker in trackers.items():
        tracker.init(points, box)
        boxes, statuses = [], []
        for scan in _scans(points):
            boxes.append(tracker.track(scan))
            statuses.append(tracker.last_status)
        runs[name] = (np.stack(boxes), statuses)
    assert 'ok' in runs['torch'][1]  # the network moved the box at least once
    for name in ('onnx file', 'onnx in memory'):
        assert runs[name][1] == runs['torch'][1]
        np.testing.assert_allclose(runs[name][0], runs['torch'][0], atol=1e-3)


def test_padding_and_budget_checks(exported):
    cfg = cfg_from_yaml_file(SMALL)
    branch = {'voxels': np.ones((5, 32, 4), np.float32), 'voxel_coords': np.ones((5, 3), np.int32),
              'voxel_num_points': np.full(5, 3, np.int32)}
    vox, num, coords = pad_branch(branch, 8)
    assert vox.shape == (8, 32, 4) and num.tolist() == [3] * 5 + [0] * 3 and (vox[5:] == 0).all()
    with pytest.raises(ValueError, match='more than the exported pillar budget 4'):
        pad_branch(branch, 4)
    assert default_pillar_budget(cfg_from_yaml_file('cfgs/kitti_models/pillartrack_car.yaml').DATA_CONFIG) == 4096
    car = cfg_from_yaml_file('cfgs/kitti_models/pillartrack_car.yaml')
    car.TEST.BACKEND, car.TEST.ONNX_FILE = 'onnx', str(exported['onnx'])
    with pytest.raises(ValueError, match='exported for grid 32,32,1'):
        build_runner(car, None)
    with pytest.raises(ValueError, match="unknown inference backend 'tensorrt'"):
        build_runner(cfg, exported['model'], backend='tensorrt')


def test_export_to_a_file_object_and_metadata(exported):
    import onnx

    buffer = io.BytesIO()
    budget = export_onnx(exported['model'], cfg_from_yaml_file(SMALL).DATA_CONFIG, buffer, pillar_budget=300)
    proto = onnx.load_from_string(buffer.getvalue())
    meta = {p.key: p.value for p in proto.metadata_props}
    assert budget == 300 and meta['pcdet_sot.pillar_budget'] == '300' and meta['pcdet_sot.grid_size'] == '32,32,1'
    assert [d.dim_value for d in proto.graph.input[3].type.tensor_type.shape.dim] == [300, 32, 4]


def test_the_readme_flow_export_then_test_py_on_the_onnx_file(tmp_path, monkeypatch):
    """README: tools/export_onnx.py (here without the KITTI scan: random pillars) writes under
    output/onnx/ of the current folder, then tools/test.py --set TEST.BACKEND onnx TEST.ONNX_FILE
    <that relative path> tracks with it (the graph takes the config's 32 points per pillar)."""
    from tiny_synthetic import make_tiny_dataset

    _, cfg_file = make_tiny_dataset(tmp_path / 'data')
    ckpt = Path('checkpoints/synthetic/pillartrack_small_car.pth').resolve()
    work = tmp_path / 'clone'
    work.mkdir()
    monkeypatch.chdir(work)
    result = _tool().main(['--cfg_file', str(cfg_file), '--ckpt', str(ckpt), '--samples', '2',
                           '--root', str(tmp_path / 'no_kitti_here')])
    assert result['source'] == 'random pillars' and result['parity']['centre'] < 1e-3
    onnx_file = Path('output') / 'onnx' / 'tiny_models' / 'tiny_car.onnx'
    assert (work / onnx_file).is_file() and Path(result['output']) == onnx_file   # here, not in the package's tree
    results = load_tool('test').main(['--cfg_file', str(cfg_file), '--ckpt', str(ckpt), '--max_tracklets', '2',
                                      '--output_root', str(tmp_path / 'out'),
                                      '--set', 'TEST.BACKEND', 'onnx', 'TEST.ONNX_FILE', str(onnx_file)])
    (summary,) = results.values()
    assert summary['tracklets'] == 2 and summary['summary']['mean_by_frame']['frames'] > 0


def test_a_sample_or_a_file_of_another_pillar_shape_is_refused(tmp_path):
    """The graph's input shape is the traced sample's: one of 8 points per pillar where the config
    has 32 is refused at export, and such a file is refused when the tracker is built."""
    cfg = cfg_from_yaml_file(SMALL)
    torch.manual_seed(0)
    model = build_model(cfg, None, torch.device('cpu'))
    sample = _tool().random_samples(cfg, 1)[0]
    assert sample['template']['voxels'].shape[1:] == (32, 4)   # MAX_POINTS_PER_VOXEL, NUM_POINT_FEATURES
    for branch in ('template', 'search'):
        sample[branch]['voxels'] = sample[branch]['voxels'][:, :8]
    with pytest.raises(ValueError, match=r'pillars are \(8, 4\).*the config feeds \(32, 4\)'):
        export_onnx(model, cfg.DATA_CONFIG, io.BytesIO(), sample=sample)
    cfg.DATA_CONFIG.DATA_PROCESSOR.MAX_POINTS_PER_VOXEL = 8   # a file exported for 8 points, then the config's 32
    path = tmp_path / 'eight.onnx'
    export_onnx(model, cfg.DATA_CONFIG, path, sample=sample)
    ours = cfg_from_yaml_file(SMALL)
    ours.TEST.BACKEND, ours.TEST.ONNX_FILE = 'onnx', str(path)
    with pytest.raises(ValueError, match=r'takes pillars of \(8, 4\).*config feeds \(32, 4\).*export it again'):
        build_runner(ours, None)
