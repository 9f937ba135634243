"""tools/demo.py end to end on a small synthetic dataset (made by the demo itself)."""
import importlib.util
import json

from pcdet_sot.config import ROOT_DIR


def test_demo_makes_data_trains_tracks_and_plots(tmp_path):
    spec = importlib.util.spec_from_file_location('pcdet_sot_tools_demo', ROOT_DIR / 'tools' / 'demo.py')
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    out = tmp_path / 'demo'
    per_class = demo.main(['--data_path', str(tmp_path / 'synthetic'), '--frames', '6', '--classes', 'Pedestrian',
                           '--train', '--epochs', '1', '--max_iters_per_epoch', '2', '--max_tracklets', '3',
                           '--num_plots', '1', '--output_dir', str(out)])
    assert (tmp_path / 'synthetic' / 'training' / 'label_02' / '0020.txt').is_file()
    assert set(per_class['Pedestrian']) == {'PillarTrack', 'previous', 'constant_velocity'}
    summary = json.loads((out / 'summary.json').read_text())
    frames = {name: res['summary']['classes']['Pedestrian']['frames']
              for name, res in summary['results']['Pedestrian'].items()}
    assert len(set(frames.values())) == 1 and frames['previous'] > 3
    assert summary['checkpoints']['Pedestrian'].endswith('checkpoint_epoch_1.pth')
    pngs = list(out.glob('bev_pedestrian_*.png'))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
