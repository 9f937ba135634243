"""One synthetic sequence: a street, its static clutter, parked and moving objects and the
moving ego vehicle, simulated at 10 Hz; per frame it hands the sensor its primitives and
ground plane in the LiDAR frame, and the labelled boxes.

World frame: x, y on the ground, z up. LiDAR frame: origin at the sensor, x along the ego's
heading, z up (the sensor is kept level, also on a slope).
"""
from dataclasses import dataclass

import numpy as np

from . import road as R
from .agents import Lanes, Spawner, ego_agent
from .layout import keep_out_zones, parked_vehicles, static_clutter
from .motion import simulate
from .shapes import object_template, place_templates, sample_size
from .sensor import PRIM_CYLINDER
from ...utils.box_utils import limit_period

FRAME_DT = 0.1
SUBSTEPS = 2
WARMUP_FRAMES = 30
LABEL_RANGE = 70.0     # objects closer than this (horizontally) are labelled
NEAR_DISTANCE = 35.0
MIN_NEAR = {'Car': 3, 'Van': 2, 'Pedestrian': 3, 'Cyclist': 2}  # moving agents near the ego
_STRIDE = {'Pedestrian': 1.4, 'Cyclist': 2.2}  # metres per gait / pedal cycle


@dataclass
class FrameInput:
    """What the sensor and the label writer need for one frame (LiDAR frame).

    prims (M, 9), owner (M,): see :mod:`.sensor`; owner indexes ``boxes``. ground (3,):
    plane coefficients. boxes (K, 7): labelled boxes; names (K,), track_ids (K,)."""
    prims: np.ndarray
    owner: np.ndarray
    ground: np.ndarray
    boxes: np.ndarray
    names: list
    track_ids: np.ndarray


def _radius(prims):
    return np.where(prims[:, 0] == PRIM_CYLINDER, prims[:, 4], np.hypot(prims[:, 4], prims[:, 5]))


class Scene:
    """A simulated sequence of ``num_frames`` frames, deterministic from ``seed``."""

    def __init__(self, seed, num_frames, mount_height=1.73, max_range=80.0):
        if num_frames < 1:
            raise ValueError(f'num_frames must be >= 1, got {num_frames}')
        rng = np.random.default_rng(seed)
        self.num_frames, self.mount_height, self.max_range = num_frames, mount_height, max_range
        slope = 0.0 if rng.random() < 0.5 else rng.uniform(0.0, 0.02)
        angle = rng.uniform(-np.pi, np.pi)
        self.slope = np.array([slope * np.cos(angle), slope * np.sin(angle)])
        u_ego0 = 150.0 + rng.uniform(0, 30)
        # long enough for the fastest ego plus the sensor range ahead
        self.road = R.main_road(rng, length=max(700.0, u_ego0 + 14.0 * (num_frames + WARMUP_FRAMES) * FRAME_DT + 250))
        self.streets = self._side_streets(rng, u_ego0)
        self._simulate_traffic(rng, u_ego0)
        self._lay_out_static(rng)
        self._assign_track_ids()

    def ground(self, x, y):
        return self.slope[0] * x + self.slope[1] * y

    def _side_streets(self, rng, u_ego0):
        """Side streets every 80-200 m, one of them always 15-60 m ahead of the ego's start
        so that every sequence has traffic turning at a junction."""
        at, u = [], rng.uniform(30, 120)
        while u < self.road.length - 40:
            at.append(u)
            u += rng.uniform(80, 200)
        near = u_ego0 + rng.uniform(15, 60)
        at = sorted([u for u in at if abs(u - near) > 40] + [near])
        return [R.SideStreet(self.road, u, rng.choice([-1, 1])) for u in at]

    def _simulate_traffic(self, rng, u_ego0):
        n_steps = (WARMUP_FRAMES + self.num_frames) * SUBSTEPS
        dt = FRAME_DT / SUBSTEPS
        self._rec = (WARMUP_FRAMES + np.arange(self.num_frames)) * SUBSTEPS
        lanes = Lanes(self.road)
        # first the ego alone, to know the stretch of road to populate
        ego = ego_agent(lanes, rng, n_steps, dt, u_ego0)
        u_alone, _ = simulate([ego], n_steps, dt)
        u_start, u_end = u_ego0, float(u_alone[0, self._rec[-1]])
        self.crossings = [float(c) for c in u_start + rng.uniform(-20, u_end - u_start + 40, rng.integers(1, 4))
                          if all(abs(c - s.u) > R.SIDE_HALF_WIDTH + 5 for s in self.streets)]
        spawner = Spawner(lanes, self.streets, self.crossings, rng, n_steps, dt)
        spawner.reserve(ego)
        agents = spawner.traffic(u_start, u_end)
        for _ in range(10):
            u, v = simulate([ego] + agents, n_steps, dt)
            ego_xy = np.stack(ego.path.pose(u[0, self._rec])[:2], axis=1)
            missing = self._missing_near(agents, u, ego_xy)
            if not missing:
                break
            frames = rng.integers(0, self.num_frames, len(missing))
            for cls, k in zip(missing, frames):
                new = spawner.near(cls, float(u[0, self._rec[k]]), int(self._rec[k]), ego)
                if new is not None:
                    agents.append(new)
        else:
            raise RuntimeError(f'could not place enough agents near the ego (missing {missing})')
        self.ego, self.agents = ego, agents
        self.ego_u = u[0, self._rec]
        self._agent_u, self._agent_v = u[1:], v[1:]

    def _missing_near(self, agents, u, ego_xy):
        count = dict.fromkeys(MIN_NEAR, 0)
        for i, a in enumerate(agents):
            x, y, _ = a.path.pose(u[i + 1, self._rec])
            if np.min(np.hypot(x - ego_xy[:, 0], y - ego_xy[:, 1])) < NEAR_DISTANCE:
                count[a.cls] += 1
        return [c for c, n in MIN_NEAR.items() for _ in range(max(MIN_NEAR[c] - count[c], 0))]

    def _lay_out_static(self, rng):
        u_lo = max(float(self.ego_u.min()) - self.max_range - 20, 0.0)
        u_hi = min(float(self.ego_u.max()) + self.max_range + 20, self.road.length)
        self.static = static_clutter(self.road, self.streets, self.crossings, u_lo, u_hi, rng, self.ground)
        self._static_r = _radius(self.static)
        keep_out = keep_out_zones(self.streets, self.crossings, R.SIDE_HALF_WIDTH, 4.0)
        parked = parked_vehicles(self.road, u_lo, u_hi, keep_out, rng)
        # objects: moving agents, then parked vehicles; poses (K, F, 4) [x, y, z_bottom, yaw]
        names = [a.cls for a in self.agents] + [p[0] for p in parked]
        sizes = [a.size for a in self.agents] + [sample_size(p[0], rng) for p in parked]
        self.names, self.sizes = names, np.array(sizes).reshape(-1, 3)
        poses = np.zeros((len(names), self.num_frames, 4))
        gait = np.zeros((len(names), self.num_frames, 2))
        for i, a in enumerate(self.agents):
            x, y, head = a.path.pose(self._agent_u[i, self._rec])
            poses[i] = np.stack([x, y, self.ground(x, y), head], axis=1)
            if a.cls in _STRIDE:
                gait[i, :, 0] = 2 * np.pi * self._agent_u[i, self._rec] / _STRIDE[a.cls]
                scale = np.clip(self._agent_v[i, self._rec] / 1.0, 0, 1) if a.cls == 'Pedestrian' else 1.0
                gait[i, :, 1] = scale
        for j, (_, u, d, yaw_off) in enumerate(parked):
            x, y, head = self.road.point(u, d)
            poses[len(self.agents) + j] = [x, y, self.ground(x, y), head + yaw_off]
        self.poses, self.gait = poses, gait
        templates = [object_template(n, s, rng) for n, s in zip(names, self.sizes)]
        self._tpl = np.concatenate(templates) if templates else np.zeros((0, 11))
        self._tpl_obj = np.repeat(np.arange(len(templates)), [t.shape[0] for t in templates])
        x, y, head = self.ego.path.pose(self.ego_u)
        self.ego_pose = np.stack([x, y, self.ground(x, y) + self.mount_height, head], axis=1)

    def _assign_track_ids(self):
        """KITTI-like ids: in order of first appearance within ``LABEL_RANGE``, then range."""
        dist = np.hypot(self.poses[:, :, 0] - self.ego_pose[None, :, 0],
                        self.poses[:, :, 1] - self.ego_pose[None, :, 1])
        self.labelled = dist < LABEL_RANGE                       # (K, F)
        self._dist = dist
        first = np.where(self.labelled.any(1), self.labelled.argmax(1), self.num_frames)
        at_first = dist[np.arange(len(first)), np.minimum(first, self.num_frames - 1)]
        order = np.lexsort((at_first, first))
        self.track_ids = np.full(len(first), -1, np.int64)
        n_tracked = int((first < self.num_frames).sum())
        self.track_ids[order[:n_tracked]] = np.arange(n_tracked)

    def frame(self, k):
        """:class:`FrameInput` of frame ``k`` (LiDAR frame)."""
        if not 0 <= k < self.num_frames:
            raise IndexError(f'frame {k} outside 0..{self.num_frames - 1}')
        ex, ey, ez, eyaw = self.ego_pose[k]
        cos, sin = np.cos(eyaw), np.sin(eyaw)
        near_static = np.hypot(self.static[:, 1] - ex, self.static[:, 2] - ey) - self._static_r < self.max_range
        drawn = self._dist[:, k] < self.max_range + 10
        lab = np.flatnonzero(self.labelled[:, k])
        lab = lab[np.argsort(self.track_ids[lab])]
        owner_of = np.full(len(self.names), -1, np.int64)
        owner_of[lab] = np.arange(lab.size)
        rows = drawn[self._tpl_obj]
        obj_prims = place_templates(self._tpl[rows], self._tpl_obj[rows], self.poses[:, k], self.gait[:, k])
        prims = np.concatenate([self.static[near_static], obj_prims])
        owner = np.concatenate([np.full(int(near_static.sum()), -1, np.int64), owner_of[self._tpl_obj[rows]]])
        dx, dy = prims[:, 1] - ex, prims[:, 2] - ey
        prims[:, 1], prims[:, 2] = dx * cos + dy * sin, -dx * sin + dy * cos
        prims[:, 3] -= eyaw
        prims[:, 6:8] -= ez
        ground = np.array([self.slope[0] * cos + self.slope[1] * sin,
                           -self.slope[0] * sin + self.slope[1] * cos, -self.mount_height])
        p = self.poses[lab, k]
        bx, by = p[:, 0] - ex, p[:, 1] - ey
        boxes = np.stack([bx * cos + by * sin, -bx * sin + by * cos,
                          p[:, 2] + self.sizes[lab, 2] / 2 - ez, *self.sizes[lab].T,
                          limit_period(p[:, 3] - eyaw)], axis=1).reshape(-1, 7)
        return FrameInput(prims, owner, ground, boxes, [self.names[i] for i in lab], self.track_ids[lab])
