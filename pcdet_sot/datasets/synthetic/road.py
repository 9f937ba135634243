"""Street geometry: smooth paths (main road, lanes, side streets) and the agents' routes.

The main road is a smooth curve with arc length ``u``; a point beside it is ``(u, d)`` with
``d`` the signed lateral offset, positive to the left of the driving direction. Traffic keeps
right: the +u lane is at ``d = -LANE``, the -u lane at ``d = +LANE``.
"""
import numpy as np

STEP = 0.25            # path sampling, metres of arc length
LANE = 1.75            # lane centre offset
BIKE = 4.25            # bike lane centre
PARK = 6.1             # parking lane centre
KERB = 7.2             # road edge
POLE = 7.45            # poles and tree trunks
WALK_IN = (8.1, 8.7)   # sidewalk band of pedestrians walking +u (mirrored on the left side)
WALK_OUT = (9.2, 10.1)  # band of those walking -u
FACADE = 10.8          # nearest building front
SIDE_HALF_WIDTH = 9.0  # no parked cars / buildings this close to a side street's axis


def _smooth(xy, sigma):
    """Gaussian smoothing of a dense polyline (samples ``STEP`` apart); ends extended straight."""
    if sigma <= 0:
        return xy
    k = int(np.ceil(3 * sigma / STEP))
    pad_lo = xy[0] + (xy[0] - xy[1]) * np.arange(k, 0, -1)[:, None]
    pad_hi = xy[-1] + (xy[-1] - xy[-2]) * np.arange(1, k + 1)[:, None]
    ext = np.concatenate([pad_lo, xy, pad_hi])
    w = np.exp(-0.5 * (np.arange(-k, k + 1) * STEP / sigma) ** 2)
    w /= w.sum()
    return np.stack([np.convolve(ext[:, i], w, mode='valid') for i in range(2)], axis=1)


def _resample(xy):
    """The polyline ``xy`` resampled every ``STEP`` m of arc length."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    xy = xy[np.concatenate([[True], seg > 1e-9])]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    if s[-1] < 2 * STEP:
        raise ValueError(f'path too short ({s[-1]:.3f} m)')
    u = np.arange(0.0, s[-1], STEP)
    return np.stack([np.interp(u, s, xy[:, 0]), np.interp(u, s, xy[:, 1])], axis=1)


class Path:
    """A smooth planar curve resampled every ``STEP`` m; poses by arc length, extended
    straight beyond both ends."""

    def __init__(self, xy, sigma=0.0):
        xy = _resample(np.asarray(xy, dtype=np.float64))
        if sigma > 0:
            xy = _resample(_smooth(xy, sigma))
        self.xy = xy
        self.length = (xy.shape[0] - 1) * STEP
        d = np.gradient(self.xy, axis=0)
        self.heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self.curvature = np.abs(np.gradient(self.heading)) / STEP

    def pose(self, u):
        """``(x, y, heading)`` arrays at arc lengths ``u`` (any shape)."""
        u = np.asarray(u, dtype=np.float64)
        n = self.xy.shape[0]
        f = np.clip(u / STEP, 0, n - 1)
        i = np.minimum(f.astype(np.int64), n - 2)
        a = f - i
        x = self.xy[i, 0] * (1 - a) + self.xy[i + 1, 0] * a
        y = self.xy[i, 1] * (1 - a) + self.xy[i + 1, 1] * a
        head = self.heading[i] * (1 - a) + self.heading[i + 1] * a
        extra = u - f * STEP  # beyond an end: continue straight
        return x + extra * np.cos(head), y + extra * np.sin(head), head

    def point(self, u, d=0.0):
        """World ``(x, y)`` of road coordinates ``(u, d)`` and the heading at ``u``."""
        x, y, head = self.pose(u)
        return x - d * np.sin(head), y + d * np.cos(head), head

    def offset_points(self, u0, u1, d):
        """Dense samples of the curve shifted by ``d`` between arc lengths ``u0`` and ``u1``
        (in that order, so ``u1 < u0`` runs backwards)."""
        n = max(int(abs(u1 - u0) / STEP), 1) + 1
        x, y, _ = self.point(np.linspace(u0, u1, n), d)
        return np.stack([x, y], axis=1)


def main_road(rng, length=700.0):
    """Straight stretches joined by gentle turns (10-35 deg), starting at the origin along +x."""
    corners, head, pos = [np.zeros(2)], 0.0, np.zeros(2)
    while np.sum(np.linalg.norm(np.diff(np.array(corners), axis=0), axis=1)) < length + 100:
        pos = pos + rng.uniform(50, 140) * np.array([np.cos(head), np.sin(head)])
        corners.append(pos)
        head += rng.choice([-1, 1]) * np.radians(rng.uniform(10, 35))
    return Path(np.array(corners), sigma=12.0)


class SideStreet:
    """A straight street leaving the main road at arc length ``u`` on side ``side`` (+1 left)."""

    def __init__(self, road, u, side, length=150.0):
        self.u, self.side = float(u), int(side)
        x, y, head = road.point(u)
        self.origin = np.array([x, y])
        self.direction = side * np.array([-np.sin(head), np.cos(head)])  # +-normal of the road
        self.tangent = np.array([np.cos(head), np.sin(head)])
        self.length = length

    def lane_points(self, outgoing=True, offset=LANE, start=0.0):
        """Dense points of the right-hand lane leaving (``outgoing``) or entering the road."""
        right = np.array([self.direction[1], -self.direction[0]])
        along = np.arange(start, self.length, STEP)
        if not outgoing:
            along, right = along[::-1], -right
        return self.origin + along[:, None] * self.direction + offset * right


def turning_route(road, u_start, d_lane, direction, street, sigma=6.0):
    """Drive the lane at ``d_lane`` from ``u_start`` in ``direction`` (+-1) and turn into
    ``street``. The side street's lane crosses the main lane at ``u_corner``."""
    right = np.array([street.direction[1], -street.direction[0]])
    u_corner = street.u + LANE * float(right @ street.tangent)
    before = road.offset_points(u_start, u_corner - direction * 2.0, d_lane)
    lateral = abs(d_lane)  # how far the side street's lane starts from the road axis
    after = street.lane_points(outgoing=True, start=lateral + 2.0 if np.sign(d_lane) == street.side else 2.0)
    return Path(np.concatenate([before, after]), sigma)


def merging_route(road, street, d_lane, direction, sigma=6.0, tail=300.0):
    """Come out of ``street`` on its incoming lane and turn onto the road's lane at
    ``d_lane``, driving on in ``direction`` (+-1)."""
    right = np.array([street.direction[1], -street.direction[0]])
    u_join = street.u - LANE * float(right @ street.tangent)
    stop = abs(d_lane) + 2.0 if np.sign(d_lane) == street.side else 2.0
    before = street.lane_points(outgoing=False, start=stop)
    after = road.offset_points(u_join + direction * 2.0, u_join + direction * tail, d_lane)
    return Path(np.concatenate([before, after]), sigma), street.length - stop


def crossing_route(road, u_start, d_from, u_cross, d_to, direction_after, tail=120.0, sigma=0.6):
    """Walk the sidewalk at ``d_from`` to ``u_cross``, cross to ``d_to``, then walk on in
    ``direction_after`` (+-1)."""
    a = road.offset_points(u_start, u_cross, d_from)
    x, y, _ = road.point(np.full(int(abs(d_to - d_from) / STEP) + 2, u_cross),
                         np.linspace(d_from, d_to, int(abs(d_to - d_from) / STEP) + 2))
    b = np.stack([x, y], axis=1)
    c = road.offset_points(u_cross, u_cross + direction_after * tail, d_to)
    return Path(np.concatenate([a, b[1:], c[1:]]), sigma)
