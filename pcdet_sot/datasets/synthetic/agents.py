"""Who moves where: the ego vehicle and the traffic around it (cars, vans, cyclists and
pedestrians), each given a route and a desired-speed profile, spawned around the ego's path.
"""
import numpy as np

from . import road as R
from .motion import Agent, speed_profile
from .shapes import sample_size

EGO_SIZE = np.array([4.6, 1.8, 1.5])
NUM_MOVING = {'Car': (8, 14), 'Van': (2, 4), 'Pedestrian': (10, 18), 'Cyclist': (3, 6)}


class Lanes:
    """Routes along the main road at a lateral offset, shared per (offset, direction)."""

    def __init__(self, road):
        self.road = road
        self._cache = {}

    def route(self, d, direction):
        key = (round(d, 3), direction)
        if key not in self._cache:
            u0, u1 = (0.0, self.road.length) if direction > 0 else (self.road.length, 0.0)
            self._cache[key] = R.Path(self.road.offset_points(u0, u1, d))
        return self._cache[key]

    def arc(self, u, direction):
        """Arc length on a lane route of the road's ``u``."""
        return u if direction > 0 else self.road.length - u


def ego_agent(lanes, rng, num_steps, dt, u0):
    """The ego car drives the +u lane: standing still (rarely), slow or in normal traffic."""
    mode = rng.choice(['still', 'slow', 'normal'], p=[0.15, 0.25, 0.6])
    if mode == 'still':
        speed = np.zeros(num_steps)
    else:
        speed = speed_profile('Car', rng, num_steps, dt)
        if mode == 'slow':
            speed = np.minimum(speed, rng.uniform(2.0, 5.0))
    return Agent('Car', EGO_SIZE, lanes.route(-R.LANE, 1), u0, speed)


class Spawner:
    """Creates agents of one sequence; rejects spawn points too close to earlier ones."""

    def __init__(self, lanes, streets, crossings, rng, num_steps, dt):
        self.road, self.streets, self.crossings = lanes.road, streets, crossings
        self.lanes = lanes
        self.rng, self.num_steps, self.dt = rng, num_steps, dt
        self._spots = []  # (x, y, half length, half width) of every spawn so far

    def _place(self, cls, path, u0, **kw):
        size = sample_size(cls, self.rng)
        x, y, head = path.pose(u0)
        if not self._clear(x, y, head, size):
            return None
        self._spots.append((float(x), float(y), size[0] / 2, size[1] / 2))
        speed = kw.pop('speed', None)
        if speed is None:
            speed = speed_profile(cls, self.rng, self.num_steps, self.dt)
        return Agent(cls, size, path, float(u0), speed, **kw)

    def _clear(self, x, y, head, size):
        """No earlier spawn overlaps this footprint (taken as parallel to it, with margins)."""
        cos, sin = np.cos(head), np.sin(head)
        for a, b, hl, hw in self._spots:
            along, across = (a - x) * cos + (b - y) * sin, -(a - x) * sin + (b - y) * cos
            if abs(along) < size[0] / 2 + hl + 1.0 and abs(across) < size[1] / 2 + hw + 0.3:
                return False
        return True

    def reserve(self, agent):
        x, y, _ = agent.path.pose(agent.u0)
        self._spots.append((float(x), float(y), agent.size[0] / 2, agent.size[1] / 2))

    def _street_ahead(self, u, direction, max_dist=70.0):
        ahead = [s for s in self.streets if 10 < direction * (s.u - u) < max_dist]
        return ahead[self.rng.integers(len(ahead))] if ahead else None

    def vehicle(self, cls, u, direction, d_abs, p_turn, speed=None):
        """A car/van (``d_abs = LANE``) or cyclist (``BIKE``) at road ``u`` going ``direction``."""
        d = -direction * d_abs
        street = self._street_ahead(u, direction) if self.rng.random() < p_turn else None
        if street is not None:
            path = R.turning_route(self.road, u - direction * 5.0, d, direction, street)
            return self._place(cls, path, 5.0, yield_predicted=True, speed=speed)
        return self._place(cls, self.lanes.route(d, direction), self.lanes.arc(u, direction), speed=speed)

    def merging(self, cls, u_lo, u_hi, d_abs):
        """A car/van/cyclist leaving a side street between ``u_lo`` and ``u_hi`` onto the road
        (either way); None if there is no such street or its spot is taken."""
        streets = [s for s in self.streets if u_lo < s.u < u_hi]
        if not streets:
            return None
        street = streets[self.rng.integers(len(streets))]
        direction = int(self.rng.choice([-1, 1]))
        path, junction = R.merging_route(self.road, street, -direction * d_abs, direction)
        return self._place(cls, path, junction - self.rng.uniform(5, 30), yield_predicted=True)

    def pedestrian(self, u, side, direction, p_cross=0.5, p_still=0.15, speed=None):
        band = R.WALK_IN if direction > 0 else R.WALK_OUT
        d = side * self.rng.uniform(*band)
        if speed is None and self.rng.random() < p_still:
            path = R.Path(self.road.offset_points(u - 5.0, u + 5.0, d))
            return self._place('Pedestrian', path, 5.0, speed=np.zeros(self.num_steps), is_vehicle=False)
        ahead = [c for c in self.crossings if 3 < direction * (c - u) < 40]
        if ahead and self.rng.random() < p_cross:
            back = -1 if self.rng.random() < 0.5 else 1
            d_to = -side * self.rng.uniform(*(R.WALK_IN if back > 0 else R.WALK_OUT))
            path = R.crossing_route(self.road, u - direction * 3.0, d, ahead[0], d_to, back)
            return self._place('Pedestrian', path, 3.0, yield_predicted=True, is_vehicle=False,
                               speed=speed)
        path = R.Path(self.road.offset_points(u - direction * 3.0, u + direction * 250.0, d))
        return self._place('Pedestrian', path, 3.0, is_vehicle=False, speed=speed)

    def near(self, cls, u_ego, step, ego, tries=20):
        """One agent of ``cls`` placed to be close to the ``ego`` at simulation step ``step``,
        when the ego is at ``u_ego``. Cars and vans mostly drive in the ego's lane just ahead of
        or behind it, wanting the ego's speeds; oncoming ones, cyclists and pedestrians are set
        back by the distance their desired speed covers until ``step``. None if no spot was
        free."""
        rng = self.rng
        for _ in range(tries):
            if cls in ('Car', 'Van') and rng.random() < 0.7:
                ahead = rng.random() < 0.5
                u = ego.u0 + (1 if ahead else -1) * rng.uniform(8, 32)
                agent = self._place(cls, ego.path, u, speed=ego.speed + (0.0 if ahead else 1.5))
            elif cls in ('Car', 'Van'):  # oncoming, timed to pass the ego
                speed = speed_profile(cls, rng, self.num_steps, self.dt, always_moving=True)
                u = u_ego + rng.uniform(-10, 20) + float(speed[:step].sum()) * self.dt
                agent = self.vehicle(cls, u, -1, R.LANE, 0.0, speed=speed)
            else:
                speed = speed_profile(cls, rng, self.num_steps, self.dt, always_moving=True)
                direction = int(rng.choice([-1, 1]))
                u = u_ego + rng.uniform(-10, 20) - direction * float(speed[:step].sum()) * self.dt
                if cls == 'Pedestrian':
                    agent = self.pedestrian(u, int(rng.choice([-1, 1])), direction, p_cross=0.0, speed=speed)
                else:
                    agent = self.vehicle(cls, u, direction, R.BIKE, 0.0, speed=speed)
            if agent is not None:
                return agent
        return None

    def traffic(self, u_start, u_end):
        """The regular population along the ego's stretch ``[u_start, u_end]``."""
        rng, out = self.rng, []
        for cls in ('Car', 'Van'):
            for _ in range(rng.integers(NUM_MOVING[cls][0], NUM_MOVING[cls][1] + 1)):
                if rng.random() < 0.2:
                    out.append(self.merging(cls, u_start - 20, u_end + 60, R.LANE))
                elif rng.random() < 0.5:
                    u = u_start + (rng.uniform(15, 120) if rng.random() < 0.6 else -rng.uniform(12, 60))
                    out.append(self.vehicle(cls, u, 1, R.LANE, 0.4))
                else:
                    out.append(self.vehicle(cls, u_end + rng.uniform(-40, 180), -1, R.LANE, 0.4))
        for _ in range(rng.integers(NUM_MOVING['Cyclist'][0], NUM_MOVING['Cyclist'][1] + 1)):
            if rng.random() < 0.2:
                out.append(self.merging('Cyclist', u_start - 20, u_end + 60, R.BIKE))
                continue
            direction = rng.choice([-1, 1])
            out.append(self.vehicle('Cyclist', rng.uniform(u_start - 30, u_end + 40), direction,
                                    R.BIKE, 0.4))
        for _ in range(rng.integers(NUM_MOVING['Pedestrian'][0], NUM_MOVING['Pedestrian'][1] + 1)):
            out.append(self.pedestrian(rng.uniform(u_start - 25, u_end + 40), rng.choice([-1, 1]),
                                       rng.choice([-1, 1])))
        return [a for a in out if a is not None]
