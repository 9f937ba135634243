"""Render randomisation of the KITTI replay (pcdet_sot/datasets/synthetic/render_randomisation.py,
make_replay --randomise_render) on a tiny sequence: 3 frames of real labels, a 16-beam sensor
of 30 m."""
import dataclasses
import json

import numpy as np
import pytest

from pcdet_sot.datasets.synthetic import render_randomisation as rr
from pcdet_sot.datasets.synthetic.replay import (ReplaySequence, replay_stamp_contents, replay_stamp_path,
                                                 stale_replay_sequences, write_replay_sequence)
from pcdet_sot.datasets.synthetic.replay_scenery import SceneryMix
from pcdet_sot.datasets.synthetic.sensor import PRIM_BOX, IntensityModel, Lidar, LidarSpec
from pcdet_sot.datasets.synthetic.stamp import RENDER_KEYS
from tool_utils import load_tool

SEQ, FRAMES = 19, 3
SPEC = LidarSpec(elevations_deg=np.linspace(2.0, -24.8, 16), num_azimuth=360, max_range=30.0)


@pytest.fixture(scope='module')
def source(kitti_root, tmp_path_factory):
    """``(label_file, calib_file)``: the first frames of a real label file, calibration 0000."""
    root = tmp_path_factory.mktemp('rr_src')
    lines = (kitti_root / 'label_02' / f'{SEQ:04d}.txt').read_text().splitlines(keepends=True)
    label = root / f'{SEQ:04d}.txt'
    label.write_text(''.join(l for l in lines if int(l.split()[0]) < FRAMES))
    return label, kitti_root / 'calib' / '0000.txt'


def _render(source, out, seed, render):
    label, calib = source
    write_replay_sequence(out, label, calib, None, SEQ, seed, lidar=Lidar(SPEC, seed=seed), render=render)
    return out


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob('*')) if p.is_file()}


def _scans(root):
    return {k: v for k, v in _files(root).items() if k.endswith('.bin')}


def _draw(seed):
    return rr.draw_render_params(seed, SEQ, SPEC.elevations_deg.size)


@pytest.fixture(scope='module')
def plain(source, tmp_path_factory):
    return _render(source, tmp_path_factory.mktemp('rr_plain'), 4, None)


@pytest.fixture(scope='module')
def randomised(source, tmp_path_factory):
    return _render(source, tmp_path_factory.mktemp('rr_rand'), 4, _draw(4))


def test_defaults_are_todays_render():
    """RenderParams() holds the plain replay's values, and each lies inside its stated range."""
    p = rr.RenderParams()
    assert (p.range_noise, p.return_dropout, p.intensity_noise, p.dead_beams, p.beam_flicker) == \
        (0.02, 0.03, 0.03, (), 0.0)
    assert p.intensity == IntensityModel(1.0, 0.35, 0.1, 0.3, 0.04)
    assert p.scenery == SceneryMix(0.85, 0.15, 1.0, 1.0, (0.3, 0.4, 0.2, 0.1))
    assert rr.params_problems(p) == []
    assert rr.frame_beam_mask(p, 0, SEQ, 0, 64) is None
    spec = rr.lidar_spec_for(p, SPEC)
    assert (spec.range_noise, spec.dropout, spec.intensity_noise) == (SPEC.range_noise, SPEC.dropout,
                                                                      SPEC.intensity_noise)


def test_draws_stay_inside_the_stated_ranges():
    """Over many seeds and sequences every draw is inside its range, and the draws spread over it."""
    draws = [rr.draw_render_params(seed, seq) for seed in range(150) for seq in range(21)]
    for p in draws:
        assert rr.params_problems(p) == [], p
    for name, bounds in (('range_noise', rr.RANGE_NOISE), ('return_dropout', rr.RETURN_DROPOUT),
                         ('beam_flicker', rr.BEAM_FLICKER)):
        values = np.array([getattr(p, name) for p in draws])
        lo, hi = bounds
        assert values.min() < lo + 0.05 * (hi - lo) and values.max() > hi - 0.05 * (hi - lo), name
    gains = np.array([p.intensity.gain for p in draws])
    assert gains.min() < 0.82 and gains.max() > 1.18
    assert {len(p.dead_beams) for p in draws} == set(range(rr.DEAD_BEAMS[0], rr.DEAD_BEAMS[1] + 1))
    assert len({p.scenery.furniture_mix for p in draws}) == len(draws)


def test_off_renders_as_today(plain, source, tmp_path):
    """Off: the stamp is today's (no render keys), the frames are those of the unchanged path
    (ReplaySequence + Lidar.scan without the new arguments), and the render through the
    randomisation with today's values writes the same scans byte for byte."""
    label, calib = source
    stamp = json.loads(replay_stamp_path(plain, SEQ).read_text())
    assert set(stamp) == {'generator_version', 'seed', 'num_frames', 'lidar_spec', 'replay_version',
                          'labels_sha256'}
    assert stamp == json.loads(json.dumps(replay_stamp_contents(4, FRAMES, SPEC, stamp['labels_sha256'])))
    replay = ReplaySequence(label, calib, None, SEQ, 4, max_range=SPEC.max_range)
    lidar, noise = Lidar(SPEC, seed=4), np.random.default_rng([4, SEQ, 2])
    for k in range(FRAMES):
        f = replay.frame(k)
        points = lidar.scan(f.prims, f.owner, f.ground, len(f.names), noise)[0]
        assert (plain / 'training' / 'velodyne' / f'{SEQ:04d}' / f'{k:06d}.bin').read_bytes() == points.tobytes()
    same = _render(source, tmp_path / 'defaults', 4, rr.RenderParams())
    assert _scans(same) == _scans(plain)
    assert json.loads(replay_stamp_path(same, SEQ).read_text())['render_randomised'] is True


def test_randomised_render_is_deterministic_per_seed(randomised, plain, source, tmp_path):
    """The same seed draws the same render and writes the same files; another seed draws
    another render and other scans."""
    assert _draw(4) == _draw(4) and _draw(4) != _draw(5)
    again = _render(source, tmp_path / 'again', 4, _draw(4))
    assert _files(again) == _files(randomised)
    other = _render(source, tmp_path / 'other', 5, _draw(5))
    assert set(_scans(other)) == set(_scans(randomised))
    assert all(_scans(other)[k] != v for k, v in _scans(randomised).items())
    assert all(_scans(plain)[k] != v for k, v in _scans(randomised).items())
    p = dataclasses.replace(_draw(4), dead_beams=(0, 5), beam_flicker=0.5)
    masks = [rr.frame_beam_mask(p, 4, SEQ, k, 16) for k in range(3)]
    assert all(not m[0] and not m[5] for m in masks)
    assert np.array_equal(masks[1], rr.frame_beam_mask(p, 4, SEQ, 1, 16))
    assert not np.array_equal(masks[0], masks[1])


def test_beam_mask_and_intensity_model_in_the_scan():
    """All beams on is the plain scan; none on returns nothing; a gain scales the intensities."""
    lidar = Lidar(SPEC, seed=0)
    prims = np.array([[PRIM_BOX, 10.0, 0.0, 0.3, 2.0, 1.0, -1.73, 0.5, 0.5]])
    owner, ground = np.full(1, -1, np.int64), np.array([0.0, 0.0, -1.73])

    def scan(**kw):
        return lidar.scan(prims, owner, ground, 0, np.random.default_rng(1), **kw)[0]

    base = scan()
    assert base.shape[0] > 100
    assert np.array_equal(scan(beam_mask=np.ones(16, bool), intensity=IntensityModel()), base)
    assert scan(beam_mask=np.zeros(16, bool)).shape[0] == 0
    brighter = scan(intensity=IntensityModel(gain=1.2))
    assert np.array_equal(brighter[:, :3], base[:, :3]) and brighter[:, 3].mean() > base[:, 3].mean()


def test_stamp_refuses_a_mismatch(plain, randomised):
    """Each folder is current only when asked the way it was rendered, with its seed."""
    assert stale_replay_sequences(plain, [SEQ], seed=4, lidar_spec=SPEC) == {}
    assert SEQ in stale_replay_sequences(plain, [SEQ], seed=4, lidar_spec=SPEC, randomise=True)
    assert stale_replay_sequences(randomised, [SEQ], seed=4, lidar_spec=SPEC, randomise=True) == {}
    assert SEQ in stale_replay_sequences(randomised, [SEQ], seed=4, lidar_spec=SPEC)
    assert SEQ in stale_replay_sequences(randomised, [SEQ], seed=5, lidar_spec=SPEC, randomise=True)
    stamp = json.loads(replay_stamp_path(randomised, SEQ).read_text())
    assert stamp[RENDER_KEYS[0]] is True
    assert stamp[RENDER_KEYS[1]] == json.loads(json.dumps(dataclasses.asdict(_draw(4))))
    assert stamp['lidar_spec']['range_noise'] == _draw(4).range_noise


def test_make_replay_flag_defaults_off():
    tool = load_tool('make_replay')
    assert tool.parse_args(['--kitti', 'k', '--out', 'o']).randomise_render is False
    assert tool.parse_args(['--kitti', 'k', '--out', 'o', '--randomise_render']).randomise_render is True
