"""Static scenery for the KITTI replay: buildings, walls, hedges, poles and trees along the
ego's path, kept out of every labelled object's way.

The labels say where the street is only through the objects on it, so the scenery is laid out
along the ego path (both sides, like the synthetic street in :mod:`.layout`) and a candidate is
dropped when it would stand on the path, on an object, or between the sensor and an object in
any frame: KITTI's annotators label what they see, and a replayed object must not vanish
behind a made-up wall. All primitives are in the scenery frame (the world frame of the oxts
poses, or the sensor frame when there are none); rows as in :mod:`.sensor`.
"""
from dataclasses import dataclass

import numpy as np

from .sensor import PRIM_BOX, PRIM_CYLINDER

PATH_EXTENSION = 90.0      # metres added before the first and after the last ego position
ROAD_HALF_WIDTH = 3.5      # nothing closer than this to the ego path
SIGHT_MARGIN = 0.3         # metres kept free around each sensor -> object line of sight
BELOW_GROUND = 1.0         # scenery starts this far under the ground (no gap on slopes)
FURNITURE = ('lamp', 'tree', 'bush', 'bin')


@dataclass(frozen=True)
class SceneryMix:
    """How much of what :func:`candidates` places (the defaults: the replay's street)."""
    building_chance: float = 0.85     # a lot along the street holds a front (else it stays empty)
    wall_share: float = 0.15          # of the fronts, low walls instead of house fronts
    front_gap: float = 1.0            # scale of the 2-10 m gaps between fronts
    furniture_spacing: float = 1.0    # scale of the 6-20 m between pieces of sidewalk furniture
    furniture_mix: tuple = (0.3, 0.4, 0.2, 0.1)  # odds of each kind of FURNITURE


def path_frame(ego_xy):
    """Arc length ``u``, points and headings of the ego path, extended at both ends.

    Args:
        ego_xy (F, 2): sensor positions per frame.
    Returns:
        ``(u (P,), xy (P, 2), heading (P,))`` sampled every metre.
    """
    ego_xy = np.asarray(ego_xy, dtype=np.float64).reshape(-1, 2)
    step = np.linalg.norm(np.diff(ego_xy, axis=0), axis=1)
    keep = np.concatenate([[True], step > 0.05])  # standing still: one point
    pts = ego_xy[keep]
    if pts.shape[0] == 1:
        head0 = head1 = 0.0
    else:
        head0 = np.arctan2(*(pts[1] - pts[0])[::-1])
        head1 = np.arctan2(*(pts[-1] - pts[-2])[::-1])
    start = pts[0] - PATH_EXTENSION * np.array([np.cos(head0), np.sin(head0)])
    end = pts[-1] + PATH_EXTENSION * np.array([np.cos(head1), np.sin(head1)])
    poly = np.vstack([start, pts, end])
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.arange(0.0, cum[-1], 1.0)
    xy = np.stack([np.interp(u, cum, poly[:, 0]), np.interp(u, cum, poly[:, 1])], axis=1)
    d = np.gradient(xy, axis=0) if xy.shape[0] > 1 else np.array([[1.0, 0.0]])
    return u, xy, np.arctan2(d[:, 1], d[:, 0])


def _along(path, u, lateral):
    """Points at arc length ``u`` and signed lateral offset ``lateral`` (left positive)."""
    pu, pxy, phead = path
    i = np.clip(np.searchsorted(pu, u), 0, pu.size - 1)
    head = phead[i]
    return pxy[i, 0] - lateral * np.sin(head), pxy[i, 1] + lateral * np.cos(head), head


def candidates(path, rng, ground_z, mix=None):
    """Candidate primitives ``(M, 9)`` along both sides of the path (``mix``: :class:`SceneryMix`)."""
    mix = mix if mix is not None else SceneryMix()
    length = path[0][-1]
    rows = []

    def add(kind, u, lateral, yaw_off, a, b, height, refl, bottom=-BELOW_GROUND):
        x, y, head = _along(path, u, lateral)
        z0 = ground_z(x, y)
        rows.append([kind, x, y, head + yaw_off, a, b, z0 + bottom, z0 + height, refl])

    for side in (-1, 1):
        u = rng.uniform(0, 10)
        while u < length:  # house fronts, now and then a wall
            size = rng.uniform(8, 35)
            if rng.random() < mix.building_chance:
                if rng.random() < mix.wall_share:
                    add(PRIM_BOX, u + size / 2, side * rng.uniform(6, 12), 0.0, size / 2, 0.15,
                        rng.uniform(1.2, 2.6), rng.uniform(0.2, 0.5))
                else:
                    depth = rng.uniform(8, 20)
                    add(PRIM_BOX, u + size / 2, side * (rng.uniform(7, 16) + depth / 2), 0.0, size / 2, depth / 2,
                        rng.uniform(3.5, 18), rng.uniform(0.15, 0.5))
            u += size + (0.0 if rng.random() < 0.5 else rng.uniform(2 * mix.front_gap, 10 * mix.front_gap))
        u = rng.uniform(0, 10)
        while u < length:  # sidewalk furniture
            lateral = side * rng.uniform(ROAD_HALF_WIDTH + 0.5, 8)
            kind = rng.choice(FURNITURE, p=mix.furniture_mix)
            if kind == 'lamp':
                r = rng.uniform(0.08, 0.15)
                add(PRIM_CYLINDER, u, lateral, 0.0, r, 0.0, rng.uniform(5, 9), rng.uniform(0.4, 0.7))
            elif kind == 'tree':
                add(PRIM_CYLINDER, u, lateral, 0.0, rng.uniform(0.12, 0.25), 0.0, 3.2, rng.uniform(0.3, 0.45))
                add(PRIM_CYLINDER, u, lateral, 0.0, rng.uniform(1.2, 2.2), 0.0, rng.uniform(5, 9),
                    rng.uniform(0.3, 0.5), bottom=3.2)
            elif kind == 'bush':
                add(PRIM_CYLINDER, u, lateral, 0.0, rng.uniform(0.4, 0.9), 0.0, rng.uniform(0.6, 1.6),
                    rng.uniform(0.2, 0.45))
            else:
                add(PRIM_CYLINDER, u, lateral, 0.0, 0.3, 0.0, 1.0, rng.uniform(0.1, 0.4))
            u += rng.uniform(6 * mix.furniture_spacing, 20 * mix.furniture_spacing)
    return np.array(rows, dtype=np.float64).reshape(-1, 9)


def _half_extent(prims):
    """Half-extents ``(M, 2)`` of each primitive's footprint rectangle (cylinders as squares)."""
    cyl = prims[:, 0] == PRIM_CYLINDER
    return np.where(cyl[:, None], prims[:, [4, 4]], prims[:, 4:6])


def blocks(prims, seg_from, seg_to, seg_radius, chunk=64):
    """``(M,)`` whether each primitive's footprint, grown by ``seg_radius``, meets any segment
    ``seg_from -> seg_to`` (``(S, 2)`` each; a zero-length segment is a disc around a point).
    Liang-Barsky clipping of every segment in every primitive's own frame."""
    prims = np.asarray(prims, dtype=np.float64).reshape(-1, 9)
    out = np.zeros(prims.shape[0], dtype=bool)
    if prims.shape[0] == 0 or len(seg_from) == 0:
        return out
    half = _half_extent(prims)
    for lo in range(0, prims.shape[0], chunk):
        p = prims[lo:lo + chunk]
        cos, sin = np.cos(p[:, 3])[:, None], np.sin(p[:, 3])[:, None]
        rel0 = seg_from[None] - p[None, :, 1:3].transpose(1, 0, 2)   # (m, S, 2)
        rel1 = seg_to[None] - p[None, :, 1:3].transpose(1, 0, 2)
        a0 = np.stack([rel0[..., 0] * cos + rel0[..., 1] * sin, -rel0[..., 0] * sin + rel0[..., 1] * cos], -1)
        a1 = np.stack([rel1[..., 0] * cos + rel1[..., 1] * sin, -rel1[..., 0] * sin + rel1[..., 1] * cos], -1)
        h = half[lo:lo + chunk, None, :] + seg_radius[None, :, None]
        d = a1 - a0
        t_lo, t_hi = np.zeros(d.shape[:2]), np.ones(d.shape[:2])
        hit = np.ones(d.shape[:2], dtype=bool)
        for ax in range(2):
            flat = np.abs(d[..., ax]) < 1e-12
            hit &= ~flat | (np.abs(a0[..., ax]) <= h[..., ax])
            with np.errstate(divide='ignore', invalid='ignore'):
                t1 = (-h[..., ax] - a0[..., ax]) / d[..., ax]
                t2 = (h[..., ax] - a0[..., ax]) / d[..., ax]
            t_lo = np.where(flat, t_lo, np.maximum(t_lo, np.minimum(t1, t2)))
            t_hi = np.where(flat, t_hi, np.minimum(t_hi, np.maximum(t1, t2)))
        out[lo:lo + chunk] = (hit & (t_lo <= t_hi)).any(axis=1)
    return out


def replay_scenery(ego_xy, ego_ground_z, sight_from, sight_to, sight_radius, rng, mix=None):
    """Scenery primitives ``(M, 9)`` for one sequence, in the scenery frame.

    Args:
        ego_xy (F, 2), ego_ground_z (F,): the sensor's position and the ground under it per frame.
        sight_from, sight_to (S, 2), sight_radius (S,): for every labelled object of every
            frame, the sensor position and the object's centre, and the object's half diagonal.
        rng: numpy Generator. mix: :class:`SceneryMix` (default: the replay's street).
    """
    ego_xy = np.asarray(ego_xy, dtype=np.float64).reshape(-1, 2)
    ego_ground_z = np.asarray(ego_ground_z, dtype=np.float64).reshape(-1)

    def ground_z(x, y):
        return float(ego_ground_z[np.argmin(np.hypot(ego_xy[:, 0] - x, ego_xy[:, 1] - y))])

    path = path_frame(ego_xy)
    prims = candidates(path, rng, ground_z, mix)
    road = blocks(prims, path[1], path[1], np.full(path[1].shape[0], ROAD_HALF_WIDTH))
    prims = prims[~road]
    sight = blocks(prims, np.asarray(sight_from, dtype=np.float64).reshape(-1, 2),
                   np.asarray(sight_to, dtype=np.float64).reshape(-1, 2),
                   np.asarray(sight_radius, dtype=np.float64).reshape(-1) + SIGHT_MARGIN)
    return prims[~sight]
