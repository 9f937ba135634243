"""A tiny nuScenes-format database for tests, written from scratch into a folder.

Two scenes of LIDAR_TOP keyframes with all the JSON tables ``NuScenes()`` loads and one
``samples/LIDAR_TOP/*.pcd.bin`` per keyframe. Every annotation with ``num_lidar_pts = n``
gets exactly ``n`` scan points inside its box (placed in GLOBAL coordinates, then moved into
the sensor frame with this module's own pose maths); the other points (ground) lie below and
away from every box. The ego pose and the sensor calibration include small pitch and roll,
so a wrong transform chain moves points out of their boxes.

``write_tiny_nuscenes(root)`` returns a :class:`TinyWorld` with what the tests compare to.
"""
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

VERSION = 'v1.0-mini'
SENSOR_TRANSLATION = (0.94, 0.02, 1.84)
SENSOR_YPR = (-np.pi / 2 + 0.01, 0.0105, -0.007)  # LIDAR_TOP is mounted about -90 deg in yaw
EGO_PITCH_ROLL = (0.005, 0.0035)
KEYFRAME_US = 500_000

# key, nuScenes category, wlh, first centre (x, y), yaw, speed (m per keyframe along the yaw), frames,
# points per frame. Speeds keep IoUs / distances of a 'keep the first box' tracker off the metric thresholds.
SCENES = [
    dict(name='tiny-0001', ego_start=(600.0, 1600.0), ego_step=(2.0, 0.5), ego_yaw=(0.3, 0.05), n_frames=4,
         objects=[
             ('car_a', 'vehicle.car', (1.8, 4.5, 1.6), (610.0, 1604.0), 0.4, 1.2, [0, 1, 2, 3], 40),
             ('car_b', 'vehicle.car', (1.9, 4.8, 1.5), (596.0, 1612.0), 1.9, 0.0, [0, 1, 2, 3], 25),
             ('ped', 'human.pedestrian.adult', (0.6, 0.7, 1.75), (603.0, 1594.0), -1.0, 0.4, [0, 1, 3], 10),
             ('barrier', 'movable_object.barrier', (2.0, 0.4, 1.0), (614.0, 1595.0), 0.0, 0.0, [0, 1, 2, 3], 5),
         ]),
    dict(name='tiny-0002', ego_start=(1800.0, 900.0), ego_step=(-1.5, 1.0), ego_yaw=(2.2, -0.04), n_frames=5,
         objects=[
             ('car_c', 'vehicle.car', (1.8, 4.4, 1.5), (1790.0, 912.0), 0.2, 0.5, [0, 1, 2, 3, 4], [0, 15, 15, 15, 15]),
             ('car_d', 'vehicle.car', (1.9, 4.6, 1.6), (1806.0, 905.0), 2.5, 1.03, [0, 1, 2, 3, 4], 30),
             ('truck', 'vehicle.truck', (2.5, 8.0, 3.2), (1782.0, 895.0), 1.2, 0.83, [0, 1, 2], 50),
             ('trailer', 'vehicle.trailer', (2.6, 10.0, 3.8), (1812.0, 920.0), -0.6, 0.0, [1, 2, 3, 4], 20),
             ('bus', 'vehicle.bus.rigid', (2.9, 11.5, 3.4), (1795.0, 930.0), 0.9, 0.0, [0, 1, 2, 3, 4], 60),
             ('child', 'human.pedestrian.child', (0.5, 0.5, 1.2), (1803.0, 892.0), 3.0, 0.26, [0, 1, 2, 3, 4], 8),
             ('wheelchair', 'human.pedestrian.wheelchair', (0.8, 1.1, 1.3), (1786.0, 908.0), 0.0, 0.2, [0, 1], 6),
         ]),
]
CATEGORIES = ['vehicle.car', 'human.pedestrian.adult', 'human.pedestrian.child', 'human.pedestrian.wheelchair',
              'vehicle.truck', 'vehicle.trailer', 'vehicle.bus.rigid', 'movable_object.barrier']
# car_a frame 0: box-local probes; "inside" only if dx = length, "outside" would be inside if swapped
PROBE_INSIDE_LOCAL = (1.89, 0.25, 0.1)
PROBE_OUTSIDE_LOCAL = (0.3, 1.2, 0.1)


def quat_from_ypr(yaw, pitch, roll):
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    return [cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
            sy * cp * sr + cy * sp * cr, sy * cp * cr - cy * sp * sr]


def quat_to_matrix(q):
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose_matrix(translation, quat):
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(quat)
    m[:3, 3] = translation
    return m


def apply(matrix, xyz):
    return np.asarray(xyz, dtype=np.float64) @ matrix[:3, :3].T + matrix[:3, 3]


def local_to_global(box, local_xyz):
    """Box-local points -> global; ``box`` = [x, y, z, l, w, h, yaw]."""
    c, s = np.cos(box[6]), np.sin(box[6])
    local = np.asarray(local_xyz, dtype=np.float64).reshape(-1, 3)
    return np.stack([box[0] + c * local[:, 0] - s * local[:, 1],
                     box[1] + s * local[:, 0] + c * local[:, 1], box[2] + local[:, 2]], axis=1)


def _token(kind, *ids):
    body = ''.join(f'{i:04x}' for i in ids)
    return (kind.encode().hex() + body).ljust(32, '0')[:32]


@dataclass
class TinyWorld:
    root: Path
    version: str
    scene_names: list
    # (scene, key) -> dict(instance_token, category, frames, boxes (T, 7) global [x,y,z,l,w,h,yaw], num_points)
    objects: dict = field(default_factory=dict)
    sensor_from_global: dict = field(default_factory=dict)  # (scene, frame) -> (4, 4)
    global_points: dict = field(default_factory=dict)       # (scene, frame) -> (N, 4) float64 x, y, z, intensity
    lidar_files: dict = field(default_factory=dict)         # (scene, frame) -> Path
    probes: dict = field(default_factory=dict)              # 'inside' / 'outside' -> (3,) global, scene 0 frame 0


def write_tiny_nuscenes(root, seed=0, break_chain=None):
    """Write the database under ``root`` and return its :class:`TinyWorld`.

    ``break_chain``: an object key whose first annotation gets ``next = ''`` (a database whose
    instance chain misses annotations, for the error test).
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    tables = {name: [] for name in ('category', 'attribute', 'visibility', 'instance', 'sensor',
                                    'calibrated_sensor', 'ego_pose', 'log', 'scene', 'sample', 'sample_data',
                                    'sample_annotation', 'map')}
    cat_tokens = {name: _token('cat', i) for i, name in enumerate(CATEGORIES)}
    tables['category'] = [dict(token=t, name=n, description=f'{n} (tiny test db)', index=i)
                          for i, (n, t) in enumerate(cat_tokens.items())]
    tables['attribute'] = [dict(token=_token('attr', 0), name='vehicle.moving', description='moving')]
    tables['visibility'] = [dict(token=str(i + 1), level=lvl, description=lvl)
                            for i, lvl in enumerate(['v0-40', 'v40-60', 'v60-80', 'v80-100'])]
    sensor_token, cs_token = _token('sensor', 0), _token('calib', 0)
    tables['sensor'] = [dict(token=sensor_token, channel='LIDAR_TOP', modality='lidar')]
    cs_quat = quat_from_ypr(*SENSOR_YPR)
    tables['calibrated_sensor'] = [dict(token=cs_token, sensor_token=sensor_token, translation=list(SENSOR_TRANSLATION),
                                        rotation=cs_quat, camera_intrinsic=[])]
    ego_from_sensor = pose_matrix(SENSOR_TRANSLATION, cs_quat)
    (root / 'maps').mkdir(parents=True, exist_ok=True)
    (root / 'samples' / 'LIDAR_TOP').mkdir(parents=True, exist_ok=True)
    (root / VERSION).mkdir(parents=True, exist_ok=True)
    _write_png(root / 'maps' / 'tiny.png')
    world = TinyWorld(root=root, version=VERSION, scene_names=[s['name'] for s in SCENES])

    for si, spec in enumerate(SCENES):
        log_token, scene_token = _token('log', si), _token('scene', si)
        tables['log'].append(dict(token=log_token, logfile=f'tiny-log-{si}', vehicle='n000',
                                  date_captured='2026-12-13', location='tiny-town'))
        n = spec['n_frames']
        sample_tokens = [_token('sample', si, k) for k in range(n)]
        sd_tokens = [_token('sd', si, k) for k in range(n)]
        frame_anns = {k: [] for k in range(n)}
        scene_boxes = {}
        for oi, (key, category, wlh, start, yaw, speed, frames, pts) in enumerate(spec['objects']):
            inst_token = _token('inst', si, oi)
            ann_tokens = [_token('ann', si, oi, k) for k in frames]
            pts = [pts] * len(frames) if np.isscalar(pts) else list(pts)
            boxes = []
            for j, k in enumerate(frames):
                w, l, h = wlh
                x = start[0] + np.cos(yaw) * speed * k
                y = start[1] + np.sin(yaw) * speed * k
                box = np.array([x, y, h / 2, l, w, h, yaw])
                boxes.append(box)
                frame_anns[k].append((key, box, pts[j]))
                nxt = ann_tokens[j + 1] if j + 1 < len(frames) else ''
                if key == break_chain and j == 0:
                    nxt = ''
                tables['sample_annotation'].append(dict(
                    token=ann_tokens[j], sample_token=sample_tokens[k], instance_token=inst_token,
                    visibility_token='4', attribute_tokens=[],
                    translation=[float(v) for v in box[:3]], size=[float(v) for v in wlh],
                    rotation=quat_from_ypr(yaw, 0.0, 0.0), prev=ann_tokens[j - 1] if j else '', next=nxt,
                    num_lidar_pts=int(pts[j]), num_radar_pts=0))
            tables['instance'].append(dict(token=inst_token, category_token=cat_tokens[category],
                                           nbr_annotations=len(frames), first_annotation_token=ann_tokens[0],
                                           last_annotation_token=ann_tokens[-1]))
            scene_boxes[key] = np.stack(boxes)
            world.objects[(spec['name'], key)] = dict(instance_token=inst_token, category=category,
                                                      frames=list(frames), boxes=np.stack(boxes),
                                                      num_points=list(pts))

        for k in range(n):
            ts = 1_600_000_000_000_000 + si * 100_000_000 + k * KEYFRAME_US
            ego_xy = np.array(spec['ego_start']) + k * np.array(spec['ego_step'])
            ego_quat = quat_from_ypr(spec['ego_yaw'][0] + k * spec['ego_yaw'][1], *EGO_PITCH_ROLL)
            ego_t = [float(ego_xy[0]), float(ego_xy[1]), 0.0]
            tables['ego_pose'].append(dict(token=sd_tokens[k], timestamp=ts, rotation=ego_quat, translation=ego_t))
            filename = f"samples/LIDAR_TOP/{spec['name']}__LIDAR_TOP__{ts}.pcd.bin"
            tables['sample_data'].append(dict(
                token=sd_tokens[k], sample_token=sample_tokens[k], ego_pose_token=sd_tokens[k],
                calibrated_sensor_token=cs_token, timestamp=ts, fileformat='pcd', is_key_frame=True,
                height=0, width=0, filename=filename, prev=sd_tokens[k - 1] if k else '',
                next=sd_tokens[k + 1] if k + 1 < n else ''))
            tables['sample'].append(dict(token=sample_tokens[k], timestamp=ts, scene_token=scene_token,
                                         prev=sample_tokens[k - 1] if k else '',
                                         next=sample_tokens[k + 1] if k + 1 < n else ''))

            global_from_sensor = pose_matrix(ego_t, ego_quat) @ ego_from_sensor
            xyz = _scan_points(rng, frame_anns[k], ego_xy)
            if si == 0 and k == 0:
                car_a = scene_boxes['car_a'][0]
                world.probes['inside'] = local_to_global(car_a, PROBE_INSIDE_LOCAL)[0]
                world.probes['outside'] = local_to_global(car_a, PROBE_OUTSIDE_LOCAL)[0]
                xyz[0] = world.probes['inside']  # the first point of car_a (it counts in num_lidar_pts)
                xyz = np.vstack([xyz, world.probes['outside'][None]])
            intensity = np.round(rng.uniform(0, 100, len(xyz)))
            sensor_xyz = apply(np.linalg.inv(global_from_sensor), xyz)
            ring = np.arange(len(xyz)) % 32
            scan = np.column_stack([sensor_xyz, intensity, ring]).astype(np.float32)
            scan.tofile(root / filename)
            world.sensor_from_global[(spec['name'], k)] = np.linalg.inv(global_from_sensor)
            world.global_points[(spec['name'], k)] = np.column_stack([xyz, intensity])
            world.lidar_files[(spec['name'], k)] = root / filename

        tables['scene'].append(dict(token=scene_token, log_token=log_token, nbr_samples=n,
                                    first_sample_token=sample_tokens[0], last_sample_token=sample_tokens[-1],
                                    name=spec['name'], description='tiny test scene'))

    tables['map'] = [dict(category='semantic_prior', token=_token('map', 0), filename='maps/tiny.png',
                          log_tokens=[log['token'] for log in tables['log']])]
    for name, rows in tables.items():
        (root / VERSION / f'{name}.json').write_text(json.dumps(rows, indent=1))
    return world


def _scan_points(rng, annotations, ego_xy, n_ground=300):
    """Object points first (``pts`` per annotation, inside 80 % of the box), then ground
    points 0.5 m under the boxes' bottom and at least 1 m outside every footprint."""
    parts = []
    for _, box, pts in annotations:
        local = rng.uniform(-0.8, 0.8, (pts, 3)) * box[3:6] / 2
        parts.append(local_to_global(box, local))
    ground = []
    while sum(len(g) for g in ground) < n_ground:
        r, a = rng.uniform(3, 35, 200), rng.uniform(0, 2 * np.pi, 200)
        cand = np.column_stack([ego_xy[0] + r * np.cos(a), ego_xy[1] + r * np.sin(a), np.full(200, -0.5)])
        keep = np.ones(len(cand), dtype=bool)
        for _, box, _ in annotations:
            c, s = np.cos(box[6]), np.sin(box[6])
            dx, dy = cand[:, 0] - box[0], cand[:, 1] - box[1]
            lx, ly = c * dx + s * dy, -s * dx + c * dy
            keep &= (np.abs(lx) > box[3] / 2 + 1.0) | (np.abs(ly) > box[4] / 2 + 1.0)
        ground.append(cand[keep])
    parts.append(np.concatenate(ground)[:n_ground])
    return np.concatenate(parts)


def _write_png(path):
    """A 4x4 grey PNG (the devkit only checks that the map mask exists)."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack('>I', len(data)) + kind + data + struct.pack('>I', zlib.crc32(kind + data))
    raw = b''.join(b'\x00' + b'\x80' * 4 for _ in range(4))
    png = (b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', 4, 4, 8, 0, 0, 0, 0))
           + chunk(b'IDAT', zlib.compress(raw)) + chunk(b'IEND', b''))
    Path(path).write_bytes(png)
