"""Static street furniture along the main road: buildings, walls, poles, signs, trees, bins,
and the parked cars and vans (which are labelled objects, so they are returned apart).

Everything is laid out in road coordinates ``(u, d)`` between two arc lengths, on both sides,
leaving side-street mouths and pedestrian crossings free.
"""
import numpy as np

from . import road as R
from .sensor import PRIM_BOX, PRIM_CYLINDER


def _box(x, y, yaw, hx, hy, zlo, zhi, refl):
    return [PRIM_BOX, x, y, yaw, hx, hy, zlo, zhi, refl]


def _cyl(x, y, radius, zlo, zhi, refl):
    return [PRIM_CYLINDER, x, y, 0.0, radius, 0.0, zlo, zhi, refl]


def keep_out_zones(streets, crossings, street_half, crossing_half):
    """``(centre u, half width, side)`` zones to leave free: side-street mouths on their own
    side of the road, pedestrian crossings on both (side 0)."""
    return [(s.u, street_half, s.side) for s in streets] + [(c, crossing_half, 0) for c in crossings]


def _free(u, half, keep_out, side):
    """Whether ``[u - half, u + half]`` on ``side`` stays clear of every keep-out zone."""
    return all(abs(u - c) > half + hw for c, hw, zs in keep_out if zs in (0, side))


def _buildings(road, side, u_lo, u_hi, keep_out, rng, ground):
    rows, u = [], u_lo
    while u < u_hi:
        length = rng.uniform(8, 35)
        kappa = road.curvature[int(np.clip(u / R.STEP, 0, road.curvature.size - 1))]
        if kappa > 1e-4:  # keep the facade within ~1 m of its line along a curve
            length = min(length, max(np.sqrt(8 / kappa), 6.0))
        mid = u + length / 2
        if _free(mid, length / 2, keep_out, side) and rng.random() > 0.08:
            face = R.FACADE + rng.uniform(0, 4)
            x0, y0, head = road.point(mid, side * face)
            if rng.random() < 0.15:  # a wall or fence instead of a house front
                depth, height, refl = 0.3, rng.uniform(1.2, 2.6), rng.uniform(0.2, 0.5)
            else:
                depth, height, refl = rng.uniform(8, 20), rng.uniform(3.5, 18), rng.uniform(0.15, 0.5)
            x, y = x0 - side * depth / 2 * np.sin(head), y0 + side * depth / 2 * np.cos(head)
            z0 = ground(x, y)
            rows.append(_box(x, y, head, length / 2, depth / 2, z0, z0 + height, refl))
        u += length + (0.0 if rng.random() < 0.6 else rng.uniform(1, 6))
    return rows


def _sidewalk_furniture(road, side, u_lo, u_hi, keep_out, rng, ground):
    rows, u = [], u_lo + rng.uniform(0, 10)
    while u < u_hi:
        kind = rng.choice(['lamp', 'tree', 'sign', 'bin'], p=[0.35, 0.4, 0.15, 0.1])
        if _free(u, 2.5, keep_out, side):
            x, y, head = road.point(u, side * R.POLE)
            z0 = ground(x, y)
            if kind == 'lamp':
                rows.append(_cyl(x, y, rng.uniform(0.08, 0.15), z0, z0 + rng.uniform(5, 9), rng.uniform(0.4, 0.7)))
            elif kind == 'tree':
                top = rng.uniform(5, 9)
                rows.append(_cyl(x, y, rng.uniform(0.12, 0.25), z0, z0 + 3.2, rng.uniform(0.3, 0.45)))
                rows.append(_cyl(x, y, rng.uniform(1.2, 2.2), z0 + 3.2, z0 + top, rng.uniform(0.3, 0.5)))
            elif kind == 'sign':
                rows.append(_cyl(x, y, 0.04, z0, z0 + 2.6, 0.5))
                rows.append(_box(x, y, head + np.pi / 2, 0.02, 0.3, z0 + 2.0, z0 + 2.6, 0.9))
            else:
                rows.append(_cyl(x, y, 0.3, z0, z0 + 1.0, rng.uniform(0.1, 0.4)))
        u += rng.uniform(8, 25)
    return rows


def _hedges(road, side, u_lo, u_hi, keep_out, rng, ground):
    """Hedges, fences and bushes at the back of the sidewalk, in front of the houses."""
    rows, u = [], u_lo + rng.uniform(0, 20)
    while u < u_hi:
        length = rng.uniform(4, 20)
        mid = u + length / 2
        if _free(mid, length / 2, keep_out, side) and rng.random() < 0.5:
            x, y, head = road.point(mid, side * (R.FACADE - 0.35))
            z0 = ground(x, y)
            if rng.random() < 0.5:
                rows.append(_box(x, y, head, length / 2, 0.3, z0, z0 + rng.uniform(0.6, 2.0),
                                 rng.uniform(0.15, 0.45)))
            else:
                for a in np.arange(-length / 2 + 0.6, length / 2 - 0.6, rng.uniform(1.2, 2.5)):
                    bx, by, _ = road.point(mid + a, side * (R.FACADE - 0.5))
                    rows.append(_cyl(bx, by, 0.5, z0, z0 + rng.uniform(0.6, 1.6), rng.uniform(0.2, 0.45)))
        u += length
    return rows


def _side_street_buildings(street, rng, ground):
    """House fronts along the first 80 m of a side street, both of its sides."""
    rows = []
    right = np.array([street.direction[1], -street.direction[0]])
    for s in (-1, 1):
        a = R.SIDE_HALF_WIDTH + 4.0
        while a < 80:
            length, depth = rng.uniform(10, 30), rng.uniform(8, 16)
            face = R.FACADE + rng.uniform(0, 3)
            c = street.origin + (a + length / 2) * street.direction + s * (face + depth / 2) * right
            head = np.arctan2(street.direction[1], street.direction[0])
            z0 = ground(c[0], c[1])
            rows.append(_box(c[0], c[1], head, length / 2, depth / 2, z0, z0 + rng.uniform(4, 15),
                             rng.uniform(0.15, 0.5)))
            a += length + rng.uniform(0, 4)
    return rows


def parked_vehicles(road, u_lo, u_hi, keep_out, rng):
    """Cars and vans in both parking lanes: list of ``(cls, u, d, yaw_offset)``; the left side
    parks facing -u like its traffic."""
    out = []
    for side in (-1, 1):
        u = u_lo
        while u < u_hi:
            stretch = rng.uniform(20, 70)
            occupied = rng.random() < 0.8
            end = min(u + stretch, u_hi)
            while occupied and u < end:
                cls = 'Van' if rng.random() < 0.15 else 'Car'
                length = 5.0 if cls == 'Van' else 4.0
                mid = u + length / 2
                if _free(mid, length / 2 + 0.5, keep_out, side) and rng.random() > 0.1:
                    out.append((cls, mid, side * (R.PARK + rng.uniform(-0.15, 0.15)),
                                (0.0 if side < 0 else np.pi) + rng.normal(0, 0.03)))
                u += length + rng.uniform(1.0, 4.0)
            u = max(u, end)
    return out


def static_clutter(road, streets, crossings, u_lo, u_hi, rng, ground):
    """``(M, 9)`` world primitives of everything static and unlabelled."""
    keep_out = keep_out_zones(streets, crossings, R.SIDE_HALF_WIDTH + 1.0, 3.0)
    street_out = keep_out_zones(streets, [], R.SIDE_HALF_WIDTH + 1.0, 0.0)
    rows = []
    for side in (-1, 1):
        rows += _buildings(road, side, u_lo, u_hi, street_out, rng, ground)
        rows += _sidewalk_furniture(road, side, u_lo, u_hi, keep_out, rng, ground)
        rows += _hedges(road, side, u_lo, u_hi, street_out, rng, ground)
    for st in streets:
        if u_lo - 80 < st.u < u_hi + 80:
            rows += _side_street_buildings(st, rng, ground)
    return np.array(rows, dtype=np.float64).reshape(-1, 9)
