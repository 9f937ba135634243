"""tools/demo.py end to end on a small synthetic dataset (made by the demo itself)."""
import json

import pytest

from pcdet_sot.datasets.synthetic import stamp_path
from tool_utils import load_tool


def load_demo():
    return load_tool('demo')


def test_demo_makes_data_trains_tracks_and_plots(tmp_path):
    demo = load_demo()
    out = tmp_path / 'demo'
    per_class = demo.main(['--data_path', str(tmp_path / 'synthetic'), '--frames', '6', '--classes', 'Pedestrian',
                           '--train', '--epochs', '1', '--max_iters_per_epoch', '2', '--max_tracklets', '3',
                           '--num_plots', '1', '--output_dir', str(out)])
    labels = sorted(p.stem for p in (tmp_path / 'synthetic' / 'training' / 'label_02').iterdir())
    assert labels == [f'{s:04d}' for s in list(range(17)) + [19, 20]]  # train and test splits, no val
    assert set(per_class['Pedestrian']) == {'PillarTrack', 'previous', 'constant_velocity'}
    summary = json.loads((out / 'summary.json').read_text())
    frames = {name: res['summary']['classes']['Pedestrian']['frames']
              for name, res in summary['results']['Pedestrian'].items()}
    assert len(set(frames.values())) == 1 and frames['previous'] > 3
    assert summary['checkpoints']['Pedestrian'].endswith('checkpoint_epoch_1.pth')
    pngs = list(out.glob('bev_pedestrian_*.png'))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_demo_with_shipped_weights_makes_only_the_test_split_and_refuses_stale_data(tmp_path, capsys):
    demo = load_demo()
    assert demo.shipped_checkpoint(demo.CLASS_CFGS['Pedestrian']).is_file()
    data, out = tmp_path / 'synthetic', tmp_path / 'demo'
    args = ['--data_path', str(data), '--frames', '4', '--classes', 'Pedestrian', '--max_tracklets', '2',
            '--num_plots', '0', '--output_dir', str(out)]
    demo.main(args)
    printed = capsys.readouterr().out
    assert 'x100; motion model constant_velocity, tracklets with >= 1 point(s) in the first box' in printed
    assert sorted(p.stem for p in (data / 'training' / 'label_02').iterdir()) == ['0019', '0020']
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['checkpoints']['Pedestrian'].endswith('checkpoints/synthetic/pillartrack_small_ped.pth')
    assert summary['environment'].startswith('Python ') and 'numpy ' in summary['environment']
    stamp_path(data, 20).unlink()
    with pytest.raises(RuntimeError, match=r'0020: .*0020.txt has no stamp.*Remove'):
        demo.main(args)
    with pytest.raises(RuntimeError, match=r'0019: .*num_frames 4 \(wanted 5\)'):
        demo.main(args[:2] + ['--frames', '5'] + args[4:])


def test_classes_take_any_case_and_have_help(capsys):
    demo = load_tool('demo')
    assert demo.parse_args(['--classes', 'car', 'PEDESTRIAN']).classes == ['Car', 'Pedestrian']
    with pytest.raises(SystemExit):
        demo.parse_args(['--classes', 'truck'])
    assert "invalid choice: 'truck'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        demo.parse_args(['--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert '--classes CLASS [CLASS ...] the classes to track, any case (default: Car Pedestrian)' in text
