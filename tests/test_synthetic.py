"""The built-in synthetic LiDAR world: ray casting, shapes, motion, KITTI output, realism."""
import numpy as np
import pytest

from pcdet_sot.datasets.kitti import KittiTrackingDataset, read_calib, read_velodyne
from pcdet_sot.datasets.synthetic import (GENERATOR_VERSION, Lidar, LidarSpec, generate_dataset, generate_sequences,
                                         sequence_inputs, stale_sequences, stamp_path)
from pcdet_sot.datasets.synthetic.labels import occlusion_levels
from pcdet_sot.datasets.synthetic.scene import Scene
from pcdet_sot.datasets.synthetic.sensor import HIT_GROUND, HIT_NONE, PRIM_BOX, PRIM_CYLINDER, cast_rays
from pcdet_sot.datasets.synthetic.shapes import CLASSES, SIZE_MEAN, object_template, place_templates, sample_size
from tool_utils import load_tool
from pcdet_sot.utils.box_utils import limit_period, points_in_box
from pcdet_sot.utils.iou3d import boxes_iou3d_matrix

GROUND = np.array([0.0, 0.0, -1.73])


@pytest.fixture(scope='module')
def lidar():
    return Lidar(seed=0)


def _scan(lidar, prims, owner=None, num_objects=1, seed=0):
    prims = np.asarray(prims, dtype=np.float64).reshape(-1, 9)
    owner = np.zeros(len(prims), np.int64) if owner is None else owner
    return lidar.scan(prims, owner, GROUND, num_objects, np.random.default_rng(seed))


def _object(cls, x, y, yaw, size=None, phase=0.0):
    """Primitives of one object standing on the ground at (x, y), and its LiDAR box."""
    size = np.array(SIZE_MEAN[cls] if size is None else size, dtype=np.float64)
    tpl = object_template(cls, size, np.random.default_rng(1))
    prims = place_templates(tpl, np.zeros(len(tpl), np.int64), [[x, y, GROUND[2], yaw]], [[phase, 1.0]])
    return prims, np.array([x, y, GROUND[2] + size[2] / 2, *size, yaw])


# ---------------------------------------------------------------- ray casting

def _reference_hits(tan_el, az, prims, ground):
    """Nearest hit range per ray by plain 3D intersection with every primitive (no culling,
    no column decomposition): slabs for boxes, quadratic + caps for cylinders."""
    el = np.arctan(tan_el)
    d = np.stack([np.cos(el)[:, None] * np.cos(az)[None], np.cos(el)[:, None] * np.sin(az)[None],
                  np.repeat(np.sin(el)[:, None], az.size, 1)], -1).reshape(-1, 3)
    best = np.full(d.shape[0], np.inf)
    who = np.full(d.shape[0], HIT_NONE)
    denom = d[:, 2] - ground[0] * d[:, 0] - ground[1] * d[:, 1]
    with np.errstate(divide='ignore'):
        tg = np.where(denom < 0, ground[2] / denom, np.inf)
    best, who = np.minimum(best, tg), np.where(tg < best, HIT_GROUND, who)
    for i, p in enumerate(prims):
        c = np.array([p[1], p[2], 0.0])
        if p[0] == PRIM_BOX:
            rot = np.array([[np.cos(p[3]), np.sin(p[3]), 0], [-np.sin(p[3]), np.cos(p[3]), 0], [0, 0, 1]])
            o, dl = rot @ (-c), d @ rot.T
            lo_b, hi_b = np.array([-p[4], -p[5], p[6]]), np.array([p[4], p[5], p[7]])
            with np.errstate(divide='ignore', invalid='ignore'):
                t1, t2 = (lo_b - o) / dl, (hi_b - o) / dl
            t_in = np.nanmax(np.minimum(t1, t2), axis=1)
            t_out = np.nanmin(np.maximum(t1, t2), axis=1)
            t = np.where((t_in <= t_out) & (t_in > 0), t_in, np.inf)
        else:
            a = d[:, 0] ** 2 + d[:, 1] ** 2
            b = -2 * (d[:, 0] * c[0] + d[:, 1] * c[1])
            disc = b * b - 4 * a * (c[0] ** 2 + c[1] ** 2 - p[4] ** 2)
            sq = np.sqrt(np.maximum(disc, 0))
            t_side = (-b - sq) / (2 * a)
            z = t_side * d[:, 2]
            t = np.where((disc >= 0) & (t_side > 0) & (z >= p[6]) & (z <= p[7]), t_side, np.inf)
            for zc in (p[6], p[7]):  # the caps
                with np.errstate(divide='ignore', invalid='ignore'):
                    tc = zc / d[:, 2]
                inside = (tc > 0) & ((tc * d[:, 0] - c[0]) ** 2 + (tc * d[:, 1] - c[1]) ** 2 <= p[4] ** 2)
                t = np.where(inside & (tc < t), tc, t)
        who = np.where(t < best, i, who)
        best = np.minimum(best, t)
    return best, who


def test_cast_rays_matches_plain_intersection():
    rng = np.random.default_rng(3)
    prims = []
    for _ in range(25):
        r, a = rng.uniform(3, 25), rng.uniform(-np.pi, np.pi)
        zlo = rng.uniform(-1.73, 0.5)
        kind = PRIM_BOX if rng.random() < 0.6 else PRIM_CYLINDER
        prims.append([kind, r * np.cos(a), r * np.sin(a), rng.uniform(-np.pi, np.pi),
                      rng.uniform(0.1, 3.0), rng.uniform(0.1, 2.0), zlo, zlo + rng.uniform(0.2, 4), 0.5])
    prims = np.array(prims)
    tan_el = np.tan(np.radians(np.linspace(5, -24.8, 16)))
    az = -np.pi + (np.arange(720) + 0.5) * 2 * np.pi / 720
    ground = np.array([0.01, -0.02, -1.73])
    t, hit, _, _, _ = cast_rays(tan_el, az, prims, np.full(len(prims), -1, np.int64), ground, 1e6, 1e-3, 0)
    ref_range, ref_who = _reference_hits(tan_el, az, prims, ground)
    rng3d = (t * np.sqrt(1 + tan_el[:, None] ** 2)).reshape(-1)
    assert np.array_equal(np.isfinite(rng3d), np.isfinite(ref_range))
    fin = np.isfinite(ref_range)
    np.testing.assert_allclose(rng3d[fin], ref_range[fin], rtol=1e-9, atol=1e-9)
    assert (hit.reshape(-1) == ref_who).mean() > 0.999  # exact ties (touching faces) may differ
    assert (ref_who >= 0).sum() > 1000 and (ref_who == HIT_GROUND).sum() > 1000


# ---------------------------------------------------------------- shapes and sensor realism

@pytest.mark.parametrize('cls', CLASSES)
def test_shapes_stay_inside_their_label_box(cls):
    rng = np.random.default_rng(0)
    for _ in range(20):
        size = sample_size(cls, rng)
        tpl = object_template(cls, size, rng)
        assert len(tpl) >= 4  # a union of primitives, not one box
        for phase in np.linspace(0, 2 * np.pi, 9):
            p = place_templates(tpl, np.zeros(len(tpl), np.int64), [[0, 0, 0, 0]], [[phase, 1.0]])
            cos, sin, box = np.abs(np.cos(p[:, 3])), np.abs(np.sin(p[:, 3])), p[:, 0] == PRIM_BOX
            ext_x = np.where(box, cos * p[:, 4] + sin * p[:, 5], p[:, 4])  # cylinders: radius
            ext_y = np.where(box, sin * p[:, 4] + cos * p[:, 5], p[:, 4])
            assert np.all(np.abs(p[:, 1]) + ext_x <= size[0] / 2 + 1e-9)
            assert np.all(np.abs(p[:, 2]) + ext_y <= size[1] / 2 + 1e-9)
            assert np.all(p[:, 6] >= -1e-9) and np.all(p[:, 7] <= size[2] + 1e-9)


@pytest.mark.parametrize('cls', ['Car', 'Pedestrian'])
def test_points_in_box_decrease_with_distance(lidar, cls):
    counts = []
    for dist in (10.0, 20.0, 40.0):
        prims, box = _object(cls, dist * np.cos(0.3), dist * np.sin(0.3), 1.0)
        points = _scan(lidar, prims)[0]
        counts.append(int(points_in_box(points, box).sum()))
    assert counts[0] > counts[1] > counts[2] > 0, counts
    assert counts[0] > 6 * counts[2], counts  # roughly 1 / distance^2


def test_fully_occluded_object_gets_no_points(lidar):
    car, box = _object('Car', 20.0, 0.0, 0.2)
    wall = np.array([[PRIM_BOX, 8.0, 0.0, 0.0, 0.15, 4.0, -1.73, 1.5, 0.4]])
    points, potential, visible, owner = _scan(lidar, np.concatenate([wall, car]),
                                              np.r_[-1, np.zeros(len(car), np.int64)])
    assert points_in_box(points, box).sum() == 0 and (owner == 0).sum() == 0
    assert potential[0] > 100 and visible[0] == 0
    assert occlusion_levels(potential, visible)[0] == 2
    free_points, potential_free, visible_free, _ = _scan(lidar, car)
    assert points_in_box(free_points, box).sum() > 100  # the same car, unhidden
    assert visible_free[0] == potential_free[0] == potential[0]


def test_partial_occlusion_levels(lidar):
    van, _ = _object('Van', 15.0, 0.0, 0.0)
    ped, _ = _object('Pedestrian', 25.0, 0.5, 0.0)  # half behind the van
    owner = np.r_[np.zeros(len(van), np.int64), np.ones(len(ped), np.int64)]
    _, potential, visible, _ = _scan(lidar, np.concatenate([van, ped]), owner, num_objects=2)
    levels = occlusion_levels(potential, visible)
    assert levels[0] == 0 and levels[1] >= 1 and 0 <= visible[1] < potential[1]


def test_frame_statistics_close_to_real_scan(kitti_root, lidar):
    real = np.fromfile(kitti_root / 'velodyne' / '0000' / '000000.bin', dtype=np.float32).reshape(-1, 4)
    scene = Scene(0, 2)
    f = scene.frame(0)
    synth = lidar.scan(f.prims, f.owner, f.ground, len(f.names), np.random.default_rng(0))[0]

    def stats(p):
        r = np.linalg.norm(p[:, :2], axis=1)
        z10, z90 = np.percentile(p[:, 2], [10, 90])
        return np.array([p.shape[0], np.median(r), np.percentile(r, 90), z90 - z10, p[:, 2].std(),
                         np.median(p[:, 3])])

    ratio = stats(synth) / stats(real)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), dict(zip(
        ['points', 'median range', 'p90 range', 'z p10-p90', 'z std', 'median intensity'], ratio))
    assert 100_000 <= synth.shape[0] <= 130_000
    assert synth.dtype == np.float32 and synth[:, 3].min() >= 0 and synth[:, 3].max() <= 1
    near = synth[np.linalg.norm(synth[:, :2], axis=1) < 15]
    assert np.percentile(near[:, 2], 10) == pytest.approx(-1.73, abs=0.15)  # ground below a 1.73 m mount


# ---------------------------------------------------------------- scenes and motion

@pytest.fixture(scope='module')
def scenes():
    return [Scene(seed, 60) for seed in (0, 1, 2)]


def test_moving_agents_are_smooth_stop_turn_and_never_collide(scenes):
    vmax = {'Car': 14.5, 'Van': 14.5, 'Cyclist': 7.0, 'Pedestrian': 2.0}
    stops = turns = 0
    for s in scenes:
        k = len(s.agents)
        xy, yaw = s.poses[:k, :, :2], s.poses[:k, :, 3]
        v = np.linalg.norm(np.diff(xy, axis=1), axis=2) / 0.1
        for i, a in enumerate(s.agents):
            assert v[i].max() <= vmax[a.cls], (a.cls, v[i].max())
            assert np.abs(np.diff(v[i])).max() / 0.1 <= 6.5, a.cls  # m/s^2
            assert np.abs(limit_period(np.diff(yaw[i]))).max() <= 0.35  # rad per frame
            stops += int(v[i].max() > 1.0 and v[i].min() < 0.05)
            turns += int(np.abs(limit_period(yaw[i] - yaw[i, 0])).max() > np.radians(30))
        for t in range(0, s.num_frames, 6):
            boxes = np.concatenate([s.poses[:, t, :2], s.poses[:, t, 2:3] + s.sizes[:, 2:3] / 2,
                                    s.sizes, s.poses[:, t, 3:4]], axis=1)
            iou = boxes_iou3d_matrix(boxes, boxes)
            np.fill_diagonal(iou, 0)
            assert iou.max() < 0.01, f'objects overlap in frame {t}'  # corners may graze
    assert stops >= 3 and turns >= 3, (stops, turns)


def test_every_class_has_objects_with_points_near_the_ego(lidar):
    scene = Scene(4, 20)
    for k in (0, 19):
        f = scene.frame(k)
        _, _, _, owner = lidar.scan(f.prims, f.owner, f.ground, len(f.names), np.random.default_rng(k))
        n_points = np.bincount(owner[owner >= 0], minlength=len(f.names))
        near = np.hypot(f.boxes[:, 0], f.boxes[:, 1]) < 40
        for cls in CLASSES:
            assert ((np.array(f.names) == cls) & near & (n_points >= 20)).sum() >= 1, (cls, k)
    assert len(set(scene.track_ids[scene.track_ids >= 0])) == (scene.track_ids >= 0).sum()


# ---------------------------------------------------------------- KITTI output

def test_labels_round_trip_through_kitti_reader(tmp_path, lidar):
    summary = generate_dataset(tmp_path, num_sequences=1, num_frames=3, seed=7)
    assert summary['frames'] == 3 and set(summary['classes']) == set(CLASSES)
    training = tmp_path / 'training'
    scene, calib, _ = sequence_inputs(7, 0, 3, lidar)
    read = read_calib(training / 'calib' / '0000.txt')
    np.testing.assert_array_equal(read.p2, calib.p2)
    lines = (training / 'calib' / '0000.txt').read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == ['P0:', 'P1:', 'P2:', 'P3:', 'R_rect', 'Tr_velo_cam', 'Tr_imu_velo']
    assert [len(ln.split()) for ln in lines] == [13] * 4 + [10, 13, 13]
    dataset = KittiTrackingDataset({'SPLITS': {'test': [0]}}, split='test', root_path=training)
    assert dataset.frame_ids('0000') == [0, 1, 2]
    for k in range(3):
        expected = scene.frame(k)
        got = dataset.get_frame('0000', k)
        order = np.argsort(got['obj_ids'])
        np.testing.assert_array_equal(got['obj_ids'][order], expected.track_ids)
        assert list(got['names'][order]) == expected.names
        boxes = got['boxes'][order]
        np.testing.assert_allclose(boxes[:, :6], expected.boxes[:, :6], atol=1e-4, rtol=0)
        assert np.abs(limit_period(boxes[:, 6] - expected.boxes[:, 6])).max() < 1e-5
        points = got['points']
        assert points.dtype == np.float32 and points.shape[1] == 4 and len(points) > 100_000
        np.testing.assert_array_equal(points, read_velodyne(training / 'velodyne' / '0000' / f'{k:06d}.bin'))
    rows = [ln.split() for ln in (training / 'label_02' / '0000.txt').read_text().splitlines()]
    assert all(len(r) == 17 for r in rows)
    trunc, occ = np.array([int(r[3]) for r in rows]), np.array([int(r[4]) for r in rows])
    assert set(trunc) <= {0, 1, 2} and set(occ) <= {0, 1, 2, 3} and (occ == 0).any() and (occ > 0).any()
    vals = np.array([[float(v) for v in r[5:]] for r in rows])
    in_image = vals[:, 1] >= 0
    assert in_image.any() and (~in_image).any()  # objects outside the camera view are labelled too
    assert np.all((vals[in_image, 1] <= vals[in_image, 3]) & (vals[in_image, 3] <= 1241))
    assert np.all((vals[in_image, 2] <= vals[in_image, 4]) & (vals[in_image, 4] <= 374))
    alpha = limit_period(vals[:, 11] - np.arctan2(vals[:, 8], vals[:, 10]))
    assert np.abs(limit_period(alpha - vals[:, 0])).max() < 1e-5


def test_generation_is_deterministic(tmp_path):
    a, b, c = tmp_path / 'a', tmp_path / 'b', tmp_path / 'c'
    for root, seed in ((a, 5), (b, 5), (c, 6)):
        generate_dataset(root, num_sequences=1, num_frames=2, seed=seed)
    files = sorted(p.relative_to(a) for p in a.rglob('*') if p.is_file())
    assert [f.parts[1] for f in files] == ['calib', 'label_02', 'synthetic', 'velodyne', 'velodyne']
    assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files)
    assert (a / files[-1]).read_bytes() != (c / files[-1]).read_bytes()


def test_sequences_made_piecewise_equal_the_whole_and_carry_stamps(tmp_path):
    whole, piece = tmp_path / 'whole', tmp_path / 'piece'
    generate_dataset(whole, num_sequences=3, num_frames=2, seed=4)
    generate_sequences(piece, [2], num_frames=2, seed=4)
    files = sorted(p.relative_to(piece) for p in piece.rglob('*') if p.is_file())
    assert len(files) == 5 and all('0002' in str(f) for f in files)
    assert all((whole / f).read_bytes() == (piece / f).read_bytes() for f in files)
    assert stale_sequences(whole, [0, 1, 2], num_frames=2, seed=4) == {}
    assert stale_sequences(piece, [1, 2], num_frames=2, seed=4) == {1: 'absent'}
    assert 'num_frames 2 (wanted 3)' in stale_sequences(piece, [2], num_frames=3, seed=4)[2]
    assert 'seed 4 (wanted 5)' in stale_sequences(piece, [2], num_frames=2, seed=5)[2]
    assert 'another lidar_spec' in stale_sequences(piece, [2], 2, 4, LidarSpec(num_azimuth=100))[2]
    stamp = stamp_path(piece, 2)
    stamp.write_text(stamp.read_text().replace(f'"generator_version": {GENERATOR_VERSION}', '"generator_version": 1'))
    assert f'generator_version 1 (wanted {GENERATOR_VERSION})' in stale_sequences(piece, [2], 2, 4)[2]
    stamp.unlink()  # what the unstamped generator of version 1 left, or an interrupted write
    assert 'has no stamp' in stale_sequences(piece, [2], 2, 4)[2]
    with pytest.raises(ValueError, match='distinct'):
        generate_sequences(piece, [3, 3], 1)


def test_make_synthetic_cli(tmp_path, capsys):
    tool = load_tool('make_synthetic')
    tool.main(['--out', str(tmp_path), '--sequences', '2', '--frames', '1', '--seed', '1'])
    assert sorted(p.name for p in (tmp_path / 'training' / 'label_02').iterdir()) == ['0000.txt', '0001.txt']
    assert (tmp_path / 'training' / 'velodyne' / '0001' / '000000.bin').is_file()
    out = capsys.readouterr().out
    assert 'Pedestrian' in out and '2 frames' in out


def test_bad_arguments_raise_clear_errors(tmp_path):
    for kwargs, match in [(dict(num_sequences=0), 'num_sequences'), (dict(num_frames=-1), 'num_frames'),
                          (dict(num_frames=2.5), 'num_frames'), (dict(seed=-3), 'seed'),
                          (dict(num_sequences='3'), 'num_sequences')]:
        with pytest.raises(ValueError, match=match):
            generate_dataset(tmp_path / 'x', **kwargs)
    not_dir = tmp_path / 'file'
    not_dir.write_text('')
    with pytest.raises(NotADirectoryError, match='file'):
        generate_dataset(not_dir, 1, 1)
    generate_dataset(tmp_path / 'done', 1, 2)
    with pytest.raises(FileExistsError, match='0000.txt'):
        generate_dataset(tmp_path / 'done', 1, 1)
    generate_dataset(tmp_path / 'done', 1, 1, overwrite=True)
    assert [p.name for p in (tmp_path / 'done' / 'training' / 'velodyne' / '0000').iterdir()] == ['000000.bin']
    with pytest.raises(ValueError, match='dropout'):
        LidarSpec(dropout=1.0)
    with pytest.raises(ValueError, match='min_range'):
        LidarSpec(min_range=90.0)
    with pytest.raises(ValueError, match="'Truck'.*Car, Van, Pedestrian, Cyclist"):
        object_template('Truck', (4, 2, 2), np.random.default_rng(0))
    lidar = Lidar(LidarSpec(num_azimuth=36))
    prims = np.array([[PRIM_BOX, 5, 0, 0, 1, 1, -1.73, 0, 0.5]])
    with pytest.raises(ValueError, match='owner has 2 rows'):
        lidar.scan(prims, np.zeros(2, np.int64), GROUND, 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match='owner ids'):
        lidar.scan(prims, np.array([1]), GROUND, 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match='NaN'):
        lidar.scan(prims * np.nan, np.zeros(1, np.int64), GROUND, 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match='num_frames'):
        Scene(0, 0)
    with pytest.raises(IndexError, match='frame 5'):
        Scene(0, 2).frame(5)
