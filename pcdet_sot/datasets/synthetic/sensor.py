"""A spinning 64-beam LiDAR (HDL-64E-like), ray-cast in numba against analytic primitives.

Every primitive is a vertical prism standing upright in the sensor frame: a box rotated by
yaw or a vertical cylinder, between heights ``zlo`` and ``zhi``. A ray's horizontal path is
the same for all beams of one azimuth column, so the 2D entry/exit distances along the column
are computed once per primitive and each beam only checks its height at those distances.

Primitive table ``prims (M, 9)`` float64, one row per primitive, sensor frame:
``[kind, cx, cy, yaw, a, b, zlo, zhi, reflectivity]``; kind 0 box (``a, b`` half-lengths along
its own x/y), kind 1 cylinder (``a`` radius). ``owner (M,)`` int: index of the labelled
object the primitive belongs to, or -1 for unlabelled clutter. Rows of one owner must be
consecutive (visibility is counted per object, once per ray).
"""
from dataclasses import dataclass, field

import numba
import numpy as np

PRIM_BOX, PRIM_CYLINDER = 0, 1
HIT_NONE, HIT_GROUND = -1, -2
_BIG = 1e30
GROUND_REFLECTIVITY = 0.3  # asphalt; each return gets a little noise on top


@dataclass(frozen=True)
class IntensityModel:
    """How a return's intensity follows from the surface (the defaults: the replay's and the
    synthetic world's model): ``gain * reflectivity * sqrt(min(cos_inc / grazing_cos, 1)) *
    (1 - range_falloff * range / max_range)``, plus noise; the ground's reflectivity is
    ``ground_reflectivity`` plus Gaussian ``ground_noise`` per return."""
    gain: float = 1.0
    range_falloff: float = 0.35
    grazing_cos: float = 0.1
    ground_reflectivity: float = GROUND_REFLECTIVITY
    ground_noise: float = 0.04


def hdl64_elevations_deg():
    """64 beam elevations: upper block +2.0 to -8.33 deg (1/3 deg), lower -8.83 to -24.8."""
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.83, -24.8, 32)
    return np.concatenate([upper, lower])


@dataclass
class LidarSpec:
    """Sensor parameters; the defaults give about 110-125k points in a street scene."""
    elevations_deg: np.ndarray = field(default_factory=hdl64_elevations_deg)
    num_azimuth: int = 2000
    mount_height: float = 1.73
    max_range: float = 80.0
    min_range: float = 2.5          # returns from the ego vehicle itself are discarded
    range_noise: float = 0.02       # metres, Gaussian, along the ray
    dropout: float = 0.03           # random per-ray loss of the return
    beam_jitter_deg: float = 0.05   # fixed per-beam elevation calibration error
    intensity_noise: float = 0.03

    def __post_init__(self):
        self.elevations_deg = np.asarray(self.elevations_deg, dtype=np.float64).reshape(-1)
        if self.elevations_deg.size == 0 or self.num_azimuth < 1:
            raise ValueError(f'LidarSpec needs at least one beam and one azimuth step, got '
                             f'{self.elevations_deg.size} beams, num_azimuth={self.num_azimuth}')
        if not 0 <= self.dropout < 1:
            raise ValueError(f'LidarSpec.dropout must be in [0, 1), got {self.dropout}')
        if not 0 < self.min_range < self.max_range:
            raise ValueError(f'LidarSpec needs 0 < min_range < max_range, got '
                             f'{self.min_range}, {self.max_range}')

    def azimuths(self):
        return -np.pi + (np.arange(self.num_azimuth) + 0.5) * (2 * np.pi / self.num_azimuth)


@numba.njit(cache=True)
def _column_index(prims, num_azimuth, max_range):
    """Azimuth columns each primitive can be seen in, as CSR (``starts``, ``items``)."""
    m = prims.shape[0]
    step = 2 * np.pi / num_azimuth
    lo = np.zeros(m, np.int64)
    hi = np.full(m, -1, np.int64)
    for i in range(m):
        cx, cy = prims[i, 1], prims[i, 2]
        rad = prims[i, 4] if prims[i, 0] == PRIM_CYLINDER else np.sqrt(prims[i, 4] ** 2 + prims[i, 5] ** 2)
        dist = np.sqrt(cx * cx + cy * cy)
        if dist - rad > max_range:
            continue
        if dist <= rad * 1.0001:
            lo[i], hi[i] = 0, num_azimuth - 1
            continue
        half = np.arcsin(rad / dist)
        centre = np.arctan2(cy, cx)
        lo[i] = int(np.floor((centre - half + np.pi) / step - 0.5))
        hi[i] = int(np.ceil((centre + half + np.pi) / step - 0.5))
        if hi[i] - lo[i] >= num_azimuth:
            lo[i], hi[i] = 0, num_azimuth - 1
    counts = np.zeros(num_azimuth + 1, np.int64)
    for i in range(m):
        for c in range(lo[i], hi[i] + 1):
            counts[c % num_azimuth + 1] += 1
    starts = np.cumsum(counts)
    fill = starts[:-1].copy()
    items = np.empty(starts[-1], np.int64)
    for i in range(m):  # primitive order is kept inside each column
        for c in range(lo[i], hi[i] + 1):
            col = c % num_azimuth
            items[fill[col]] = i
            fill[col] += 1
    return starts, items


@numba.njit(cache=True)
def _enter_exit_2d(prims, i, ca, sa):
    """Horizontal distances where the column ray enters/leaves primitive ``i`` and the cosine
    between the ray and the entry face normal; ``t_in > t_out`` means a miss."""
    cx, cy = prims[i, 1], prims[i, 2]
    if prims[i, 0] == PRIM_CYLINDER:
        r = prims[i, 4]
        b = -(cx * ca + cy * sa)
        cc = cx * cx + cy * cy - r * r
        disc = b * b - cc
        if disc < 0:
            return 1.0, 0.0, 0.0
        sq = np.sqrt(disc)
        return -b - sq, -b + sq, sq / r
    cos, sin = np.cos(prims[i, 3]), np.sin(prims[i, 3])
    ox, oy = -(cx * cos + cy * sin), cx * sin - cy * cos  # sensor origin in the box frame
    dx, dy = ca * cos + sa * sin, -ca * sin + sa * cos
    hx, hy = prims[i, 4], prims[i, 5]
    t_in, t_out, cos_in = -_BIG, _BIG, 0.0
    if abs(dx) < 1e-12:
        if abs(ox) > hx:
            return 1.0, 0.0, 0.0
    else:
        t1, t2 = (-hx - ox) / dx, (hx - ox) / dx
        if t1 > t2:
            t1, t2 = t2, t1
        t_in, t_out, cos_in = t1, t2, abs(dx)
    if abs(dy) < 1e-12:
        if abs(oy) > hy:
            return 1.0, 0.0, 0.0
    else:
        t1, t2 = (-hy - oy) / dy, (hy - oy) / dy
        if t1 > t2:
            t1, t2 = t2, t1
        if t1 > t_in:
            t_in, cos_in = t1, abs(dy)
        t_out = min(t_out, t2)
    return t_in, t_out, cos_in


@numba.njit(cache=True)
def cast_rays(tan_el, azimuths, prims, owner, ground, max_range, min_range, num_objects):
    """Cast every (beam, azimuth) ray; nearest hit wins.

    Args:
        tan_el (B,): tangent of each beam's elevation. azimuths (A,): column angles.
        prims (M, 9), owner (M,): see the module docstring.
        ground (3,): plane ``z = g0 * x + g1 * y + g2`` in the sensor frame.
    Returns:
        t (B, A) horizontal hit distance (inf where nothing is hit), hit (B, A) int32
        (primitive row, ``HIT_GROUND`` or ``HIT_NONE``), cos_inc (B, A) incidence cosine,
        potential (num_objects,) rays that would hit each object were nothing in front of it,
        visible (num_objects,) rays whose nearest hit is the object. Range limits apply to
        all three counts.
    """
    nb, na = tan_el.shape[0], azimuths.shape[0]
    t_best = np.full((nb, na), np.inf)
    hit = np.full((nb, na), HIT_NONE, np.int32)
    cos_inc = np.zeros((nb, na), np.float32)
    potential = np.zeros(num_objects, np.int64)
    visible = np.zeros(num_objects, np.int64)
    starts, items = _column_index(prims, na, max_range)
    inv_cos_el = np.sqrt(1.0 + tan_el * tan_el)
    t_max = max_range / inv_cos_el
    t_min = min_range / inv_cos_el
    t_obj = np.empty(nb)
    h_obj = np.empty(nb, np.int64)
    c_obj = np.empty(nb)
    for j in range(na):
        ca, sa = np.cos(azimuths[j]), np.sin(azimuths[j])
        slope = ground[0] * ca + ground[1] * sa
        for b in range(nb):
            denom = tan_el[b] - slope
            if denom < 0:
                tg = ground[2] / denom
                if t_min[b] <= tg <= t_max[b]:
                    t_best[b, j] = tg
                    hit[b, j] = HIT_GROUND
                    nz = 1.0 / np.sqrt(1.0 + ground[0] ** 2 + ground[1] ** 2)
                    cos_inc[b, j] = abs((tan_el[b] - ground[0] * ca - ground[1] * sa) * nz) / inv_cos_el[b]
        k = starts[j]
        while k < starts[j + 1]:
            # one group: all consecutive primitives of one owner (a single one for clutter)
            first = items[k]
            grp = owner[first]
            t_obj[:] = np.inf
            while True:
                i = items[k]
                t_in, t_out, hcos = _enter_exit_2d(prims, i, ca, sa)
                if t_in <= t_out and t_out > 0:
                    zlo, zhi = prims[i, 6], prims[i, 7]
                    for b in range(nb):
                        s = tan_el[b]
                        lo, hi = max(t_in, t_min[b]), min(t_out, t_max[b])
                        if lo > hi or lo >= t_obj[b]:
                            continue
                        z = lo * s
                        if zlo <= z <= zhi:
                            th, ch = lo, hcos / inv_cos_el[b]
                        elif z > zhi and s < 0:
                            th, ch = zhi / s, abs(s) / inv_cos_el[b]
                        elif z < zlo and s > 0:
                            th, ch = zlo / s, abs(s) / inv_cos_el[b]
                        else:
                            continue
                        if th <= hi and th < t_obj[b]:
                            t_obj[b], h_obj[b], c_obj[b] = th, i, ch
                k += 1
                if grp < 0 or k >= starts[j + 1] or owner[items[k]] != grp:
                    break
            for b in range(nb):
                if t_obj[b] < np.inf:
                    if grp >= 0:
                        potential[grp] += 1
                    if t_obj[b] < t_best[b, j]:
                        t_best[b, j], hit[b, j], cos_inc[b, j] = t_obj[b], h_obj[b], c_obj[b]
        if num_objects > 0:
            for b in range(nb):
                if hit[b, j] >= 0 and owner[hit[b, j]] >= 0:
                    visible[owner[hit[b, j]]] += 1
    return t_best, hit, cos_inc, potential, visible


class Lidar:
    """Turns a scene (primitive table + ground plane, sensor frame) into a KITTI-like scan."""

    def __init__(self, spec=None, seed=0):
        self.spec = spec if spec is not None else LidarSpec()
        rng = np.random.default_rng(seed)
        el = np.radians(self.spec.elevations_deg + rng.normal(0, self.spec.beam_jitter_deg,
                                                              self.spec.elevations_deg.size))
        self.tan_el = np.tan(el)
        self.azimuths = self.spec.azimuths()

    def scan(self, prims, owner, ground, num_objects, rng, beam_mask=None, intensity=None):
        """One sweep.

        Args:
            prims (M, 9), owner (M,): the primitives (module docstring), owner ids in
                ``[0, num_objects)`` or -1. ground (3,): the ground plane. rng: a numpy
                Generator for the noise and dropout.
            beam_mask (B,) bool: beams that return anything this sweep (default all); the
                noise draws are the same either way.
            intensity: :class:`IntensityModel` (default ``IntensityModel()``).
        Returns:
            points (N, 4) float32 ``[x, y, z, intensity]``; potential, visible (num_objects,)
            ray counts per object (before dropout, see :func:`cast_rays`); point_owner (N,)
            (-1: ground or clutter).
        """
        prims = np.ascontiguousarray(prims, dtype=np.float64).reshape(-1, 9)
        owner = np.ascontiguousarray(owner, dtype=np.int64).reshape(-1)
        if owner.shape[0] != prims.shape[0]:
            raise ValueError(f'owner has {owner.shape[0]} rows, prims has {prims.shape[0]}')
        if not np.isfinite(prims).all():
            raise ValueError('primitive table contains NaN or inf')
        if owner.size and not -1 <= owner.min() <= owner.max() < num_objects:
            raise ValueError(f'owner ids must be -1 or in [0, num_objects={num_objects}), '
                             f'got {owner.min()}..{owner.max()}')
        t, hit, cos_inc, potential, visible = cast_rays(
            self.tan_el, self.azimuths, prims, owner, np.asarray(ground, dtype=np.float64),
            self.spec.max_range, self.spec.min_range, int(num_objects))
        spec = self.spec
        keep = (hit != HIT_NONE) & (rng.random(hit.shape) >= spec.dropout)
        if beam_mask is not None:
            keep &= np.asarray(beam_mask, dtype=bool).reshape(-1, 1)
        model = intensity if intensity is not None else IntensityModel()
        b_idx, a_idx = np.nonzero(keep)
        th = t[b_idx, a_idx]
        s = self.tan_el[b_idx]
        rng3d = th * np.sqrt(1 + s * s) + rng.normal(0, spec.range_noise, th.shape[0])
        th = rng3d / np.sqrt(1 + s * s)
        az = self.azimuths[a_idx]
        h = hit[b_idx, a_idx]
        refl = np.where(h >= 0, prims[np.maximum(h, 0), 8], 0.0)
        on_ground = h == HIT_GROUND
        refl[on_ground] = model.ground_reflectivity + rng.normal(0, model.ground_noise, int(on_ground.sum()))
        # returns weaken at grazing incidence and with range, as in the KITTI scans
        grazing = np.sqrt(np.minimum(cos_inc[b_idx, a_idx] / model.grazing_cos, 1.0))
        inten = model.gain * refl * grazing * (1 - model.range_falloff * rng3d / spec.max_range)
        inten = np.clip(np.round(inten + rng.normal(0, spec.intensity_noise, th.shape[0]), 2), 0, 1)
        points = np.stack([th * np.cos(az), th * np.sin(az), th * s, inten], axis=1).astype(np.float32)
        point_owner = np.where(h >= 0, owner[np.maximum(h, 0)], -1)
        return points, potential, visible, point_owner
