"""The analysis tools end to end on a tiny synthetic dataset and tiny models: ablation runner
(trains two variants for one iteration each), robustness table, VFE histograms, t-SNE."""
import json

import numpy as np
import pytest

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets import build_dataloader
from pcdet_sot.tracking.metrics import precision_auc, success_auc
from pcdet_sot.utils import checkpoint as ck
import tiny_synthetic
from tool_utils import load_tool

MAX_PNG_BYTES = 300 * 1024


ablate, robustness, histograms, tsne = (load_tool(f'analysis/{n}') for n in ('ablate', 'eval_robustness',
                                                                              'vfe_histograms', 'tsne_features'))
VARIANTS = {'d1111_pfe': ('1111:PFE', 'PillarVFE', [1, 1, 1, 1]),
            'd2111_pepfe': ('2,1,1,1:PE-PFE', 'PyramidPillarVFE', [2, 1, 1, 1])}


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp('analysis')
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tiny_synthetic, 'NUM_FRAMES', 6)  # short tracklets: few network calls per evaluation
        _, cfg_file = tiny_synthetic.make_tiny_dataset(root)
    out = root / 'output'
    rows = ablate.main(['--cfg_file', str(cfg_file), '--variants', *[v[0] for v in VARIANTS.values()],
                        '--epochs', '1', '--iters', '1', '--batch_size', '2', '--max_tracklets', '2',
                        '--eval_batch_size', '2', '--output_root', str(out)])
    rows = {r['variant']: r for r in rows}
    cfgs = {name: row['cfg_file'] for name, row in rows.items()}  # variant.yaml of each run, for the other tools
    return dict(root=root, cfg_file=cfg_file, out=out, rows=rows, cfgs=cfgs)


def _ckpt(run, name):
    return run['rows'][name]['ckpt']


def _png_ok(path):
    data = open(path, 'rb').read()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and 1000 < len(data) < MAX_PNG_BYTES, (path, len(data))


def test_parse_variant():
    spec = ablate.parse_variant('3,4,6,3:PE-PFE')
    assert spec['name'] == 'd3463_pepfe' and spec['depths'] == [3, 4, 6, 3]
    assert spec['overrides'] == ['MODEL.BACKBONE_2D.DEPTHS', '[3,4,6,3]', 'MODEL.VFE.NAME', 'PyramidPillarVFE']
    assert ablate.parse_variant('3111:PFE')['overrides'][1] == '[3,1,1,1]'
    for bad, message in (('3111', 'DEPTHS:VFE'), ('3x11:PFE', 'positive integers'), ('3111:PointNet', 'valid: PFE')):
        with pytest.raises(ValueError, match=message):
            ablate.parse_variant(bad)


def test_ablation_trains_each_variant_and_tabulates(run):
    rows = run['rows']
    assert list(rows) == list(VARIANTS)
    for name, (_, vfe, depths) in VARIANTS.items():
        row = rows[name]
        assert row['depths'] == depths and row['epoch'] == 1 and row['tracklets'] == 2
        # the overrides reached training: the PFN input is 10 (PFE) or 40 (PE-PFE) channels wide
        state = ck.load_checkpoint(row['ckpt'])['model_state']
        assert state['vfe.pfn_layers.0.linear.weight'].shape[1] == (10 if vfe == 'PillarVFE' else 40)
        assert sum(k.startswith('backbone_2d.stages.0.') and k.endswith('norm1.weight') for k in state) == depths[0]
        # the table's scores are tools/test.py's summary of that checkpoint, i.e. of its per-frame records
        eval_dir = run['out'] / 'tiny_models' / 'tiny_car' / f'ablate_{name}' / 'eval' / 'epoch_1' / 'test' / 'ablate'
        summary = json.loads((eval_dir / 'summary.json').read_text())
        assert summary['summary']['mean_by_frame']['success'] == pytest.approx(row['success'])
        records = json.loads((eval_dir / 'results.json').read_text())
        assert len({r['tracklet'] for r in records}) == 2
        assert row['success'] == pytest.approx(success_auc([r['iou'] for r in records]))
        assert row['precision'] == pytest.approx(precision_auc([r['distance'] for r in records]))
        # the run's variant.yaml is the config plus the overrides
        variant_cfg = cfg_from_yaml_file(row['cfg_file'])
        assert variant_cfg.MODEL.VFE.NAME == vfe and variant_cfg.MODEL.BACKBONE_2D.DEPTHS == depths
        assert variant_cfg.DATA_CONFIG.DATA_PATH == cfg_from_yaml_file(run['cfg_file']).DATA_CONFIG.DATA_PATH
    assert rows['d2111_pepfe']['backbone_gmacs_per_map'] > rows['d1111_pfe']['backbone_gmacs_per_map'] > 0
    table = (run['out'] / 'ablation' / 'tiny_car' / 'ablation.md').read_text()
    assert table.count('\n') == 4 and '| d2111_pepfe | [2, 1, 1, 1] | PE-PFE |' in table
    saved = json.loads((run['out'] / 'ablation' / 'tiny_car' / 'ablation.json').read_text())
    assert [r['variant'] for r in saved['rows']] == list(VARIANTS) and saved['settings']['iters'] == 1


def test_ablation_macs_only_gives_the_cost_column(run, tmp_path):
    rows = ablate.main(['--cfg_file', str(run['cfg_file']), '--variants', '1111:PFE', '--macs_only',
                        '--output_dir', str(tmp_path)])
    trained = run['rows']['d1111_pfe']
    assert rows[0]['backbone_gmacs_per_map'] == trained['backbone_gmacs_per_map']
    assert rows[0]['params_m'] == trained['params_m'] and rows[0]['grid'] == [32, 32]
    assert 'success' not in rows[0] and 'Success' not in (tmp_path / 'ablation.md').read_text()


def test_robustness_table(run, tmp_path):
    names = list(VARIANTS)
    rows = robustness.main(['--cfg_file', *[str(run['cfgs'][n]) for n in names],
                            '--ckpt', *[_ckpt(run, n) for n in names], '--names', 'PFE', 'PE-PFE',
                            '--perturbations', 'none', 'rotation', 'scale', '--max_tracklets', '2',
                            '--batch_size', '2', '--output_dir', str(tmp_path)])
    assert list(rows) == ['PFE', 'PE-PFE']
    for row_name, variant in zip(rows, names):
        row = rows[row_name]
        assert row['category'] == 'Car'
        # clean = the ablation's evaluation of the same checkpoint (one evaluator)
        assert row['none']['success'] == pytest.approx(run['rows'][variant]['success'])
        assert row['none']['precision'] == pytest.approx(run['rows'][variant]['precision'])
        assert row['rotation']['frames'] == row['none']['frames'] == row['scale']['frames'] > 0
    table = (tmp_path / 'robustness.md').read_text()
    assert '| PE-PFE | Car |' in table and 'Rotation Succ.' in table and 'Translation' not in table
    saved = json.loads((tmp_path / 'robustness.json').read_text())
    assert saved['settings']['seed'] == 0 and set(saved['rows']['PFE']) >= {'none', 'rotation', 'scale'}
    with pytest.raises(SystemExit):
        robustness.main(['--cfg_file', 'a.yaml', 'b.yaml', 'c.yaml', '--ckpt', 'x.pth', 'y.pth'])
    # --tracklet_stride: every k-th test tracklet
    cfg = robustness.load_cfg(run['cfgs']['d1111_pfe'])
    strided = robustness.evaluate_checkpoint(cfg, _ckpt(run, 'd1111_pfe'), ['translation'], tracklet_stride=3,
                                             max_tracklets=2, batch_size=2)
    tracklets = build_dataloader(cfg.DATA_CONFIG, 1, False, training=False)[0].tracklets
    assert strided['translation']['tracklets'] == 2
    assert strided['translation']['frames'] == len(tracklets[0]) + len(tracklets[3])


def test_vfe_histograms(run, tmp_path):
    prefix = tmp_path / 'vfe'
    report = histograms.main(['--cfg_file', str(run['cfgs']['d2111_pepfe']), '--ckpt', _ckpt(run, 'd2111_pepfe'),
                              '--output', str(prefix), '--num_samples', '4', '--min_points', '5'])
    for path in report['figures'].values():
        _png_ok(path)
    assert len(report['channels']['pfe']) == 10 and len(report['channels']['pepfe']) == 40
    assert report['channels']['pepfe'][:4] == ['x:q8', 'x:q4', 'x:q2', 'x:res']
    shifts = report['tv_shift']
    assert set(shifts) == {'scale', 'translation', 'rotation'}
    for s in shifts.values():
        assert 0 < s['pfe'] <= 1 and 0 <= s['pepfe'] <= 1 and 0 <= s['pillar'] <= 1
    assert json.loads((tmp_path / 'vfe.json').read_text())['tv_shift'] == shifts
    # identity "perturbations": every distribution is unchanged
    same = histograms.analyse(histograms.parse_args(
        ['--cfg_file', str(run['cfgs']['d2111_pepfe']), '--output', str(tmp_path / 'same'), '--num_samples', '4',
         '--min_points', '5', '--scale', '1', '--translation', '0', '0', '0', '--rotation', '0']))
    assert all(v == 0.0 for s in same['shifts'].values() for v in s.values())
    original = same['per_condition']['original']
    assert len(original['pfe']) == report['points']['original'] > 0
    assert original['pepfe'].shape == (len(original['pfe']), 40)


def test_tsne_two_checkpoints(run, tmp_path):
    names = list(VARIANTS)
    common = ['--cfg_file', *[str(run['cfgs'][n]) for n in names], '--ckpt', *[_ckpt(run, n) for n in names],
              '--num_samples', '8', '--min_points', '5', '--perplexity', '5']
    fg = tsne.main(common + ['--color_by', 'foreground', '--stage', '2', '--pool', 'mean',
                             '--output', str(tmp_path / 'fg.png')])
    _png_ok(tmp_path / 'fg.png')
    assert fg['labels']['foreground'] == 8 and fg['labels']['background'] > 0
    assert list(fg['models']) == [f'ablate_{n}/checkpoint_epoch_1.pth' for n in names]  # default labels
    assert [m['feature_dim'] for m in fg['models'].values()] == [64, 64]  # EMBED_DIMS[1] of the small model
    for m in fg['models'].values():
        assert -1 <= m['silhouette_features'] <= 1 and -1 <= m['silhouette_embedding'] <= 1
    cls = tsne.main(common + ['--color_by', 'class', '--categories', 'Car', 'Pedestrian', '--names', 'a', 'b',
                              '--output', str(tmp_path / 'cls.png')])
    _png_ok(tmp_path / 'cls.png')
    assert set(cls['labels']) == {'Car', 'Pedestrian'} and list(cls['models']) == ['a', 'b']
    assert json.loads((tmp_path / 'cls.json').read_text())['stage'] == 4


def test_pool_map_center_and_mean():
    fmap = np.arange(2 * 1 * 4 * 5, dtype=np.float64).reshape(2, 1, 4, 5)
    center = tsne.pool_map(fmap, 'center')
    np.testing.assert_allclose(center[:, 0], fmap[:, 0, 1:3, 2].mean(axis=1))
    np.testing.assert_allclose(tsne.pool_map(fmap, 'mean')[:, 0], fmap.mean(axis=(1, 2, 3)))
    assert center.shape == (2, 1)
