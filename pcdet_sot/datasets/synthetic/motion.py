"""Agents moving along their routes: desired-speed profiles, car following and yielding.

Each agent advances along its own :class:`~.road.Path` by arc length. Per time step it looks
along its route ahead: anything standing on it (within the two half-widths) limits the speed
to what lets it stop in time; agents that ``yield_predicted`` (pedestrians, turning traffic)
also stop for vehicles predicted to cross their route within 3 s. Curves limit speed through
a maximum lateral acceleration, so turns are taken slowly.
"""
from dataclasses import dataclass

import numba
import numpy as np

from .road import STEP

# per class: cruise speed range (m/s), probability of a stop per speed change, accel, decel
MOTION = {
    'Car': dict(speed=(4.0, 13.0), p_stop=0.2, accel=2.0, decel=3.0, look=35.0, gap=2.0),
    'Van': dict(speed=(3.5, 11.0), p_stop=0.2, accel=1.5, decel=3.0, look=35.0, gap=2.0),
    'Cyclist': dict(speed=(2.5, 6.5), p_stop=0.15, accel=1.0, decel=2.5, look=15.0, gap=1.0),
    'Pedestrian': dict(speed=(0.6, 1.8), p_stop=0.2, accel=1.0, decel=2.0, look=4.0, gap=0.3),
}
_LATERAL_ACCEL = 3.0    # m/s^2 in curves
_YIELD_REACH = {'Pedestrian': 3.0}  # metres of route ahead checked for crossing vehicles
_YIELD_REACH_VEHICLE = 14.0


@dataclass
class Agent:
    """One moving object. ``path`` is its route, ``u0`` its arc length at the start of the
    simulation; ``speed`` is the desired speed per simulation step (built by
    :func:`speed_profile`)."""
    cls: str
    size: np.ndarray          # (l, w, h)
    path: object              # road.Path
    u0: float
    speed: np.ndarray = None
    yield_predicted: bool = False
    is_vehicle: bool = True


def speed_profile(cls, rng, num_steps, dt, always_moving=False):
    """Desired speed per step: cruise levels held for 2-8 s, sometimes a stop of 1-5 s."""
    cfg = MOTION[cls]
    out = np.empty(num_steps)
    k = 0
    while k < num_steps:
        if not always_moving and rng.random() < cfg['p_stop']:
            level, hold = 0.0, rng.uniform(1.0, 5.0)
        else:
            level, hold = rng.uniform(*cfg['speed']), rng.uniform(2.0, 8.0)
        n = max(int(hold / dt), 1)
        out[k:k + n] = level
        k += n
    return out


@numba.njit(cache=True)
def _path_xy(xy, start, n, u):
    f = min(max(u / STEP, 0.0), n - 1.0)
    i = min(int(f), n - 2)
    a = f - i
    p0, p1 = xy[start + i], xy[start + i + 1]
    x = p0[0] * (1 - a) + p1[0] * a
    y = p0[1] * (1 - a) + p1[1] * a
    extra = u - f * STEP
    if extra != 0.0:
        dx, dy = p1[0] - p0[0], p1[1] - p0[1]
        norm = np.sqrt(dx * dx + dy * dy)
        x += extra * dx / norm
        y += extra * dy / norm
    return x, y


@numba.njit(cache=True)
def _poses(xy, start, n, u, v, pos, hd, vel):
    for i in range(u.shape[0]):
        x, y = _path_xy(xy, start[i], n[i], u[i])
        x2, y2 = _path_xy(xy, start[i], n[i], u[i] + 0.5)
        pos[i, 0], pos[i, 1] = x, y
        hd[i, 0], hd[i, 1] = (x2 - x) * 2, (y2 - y) * 2
        vel[i, 0], vel[i, 1] = hd[i, 0] * v[i], hd[i, 1] * v[i]


@numba.njit(cache=True)
def _command(i, xy, curv, start, n, u, v, v_des, pos, hd, vel, half_l, half_w, is_vehicle,
             yield_reach, decel, look, gap0, ahead):
    """Speed command and allowed deceleration of agent ``i``."""
    k_agents = u.shape[0]
    v_safe = 1e9
    reach_max = max(look[i], yield_reach[i]) + half_l[i]
    n_s = int(reach_max / 0.5) + 1
    for q in range(n_s):  # the route ahead, sampled every 0.5 m
        ahead[q, 0], ahead[q, 1] = _path_xy(xy, start[i], n[i], u[i] + 0.5 * q)
    for j in range(k_agents):
        if j == i:
            continue
        dxy = np.sqrt((pos[j, 0] - pos[i, 0]) ** 2 + (pos[j, 1] - pos[i, 1]) ** 2)
        if dxy > reach_max + half_l[j] + 20.0:
            continue
        # my route's samples against j's footprint grown by my half width
        reach_l, reach_w = half_l[j] + half_w[i] + 0.5, half_w[j] + half_w[i] + 0.5
        # yield to crossing or oncoming vehicles, not to those following in my direction
        crossing = hd[i, 0] * hd[j, 0] + hd[i, 1] * hd[j, 1] < 0.7
        n_pred = 7 if (yield_reach[i] > 0 and is_vehicle[j] and crossing) else 1
        for p in range(n_pred):
            tau = 0.5 * p
            px, py = pos[j, 0] + vel[j, 0] * tau, pos[j, 1] + vel[j, 1] * tau
            reach = look[i] if p == 0 else yield_reach[i]
            for q in range(min(int((reach + half_l[i]) / 0.5) + 1, n_s)):
                rx, ry = ahead[q, 0] - px, ahead[q, 1] - py
                if abs(rx * hd[j, 0] + ry * hd[j, 1]) < reach_l and abs(ry * hd[j, 0] - rx * hd[j, 1]) < reach_w:
                    d = 0.5 * q
                    if p == 0:  # in the way now: keep a stopping distance behind it
                        v_obs = max(vel[j, 0] * hd[i, 0] + vel[j, 1] * hd[i, 1], 0.0)
                        room = d - half_l[i] - gap0[i]
                    elif d > half_l[i] + 0.5:  # a predicted conflict ahead: wait before it
                        v_obs, room = 0.0, d - half_l[i] - half_w[j] - 1.0 - gap0[i]
                    else:
                        break
                    v_safe = min(v_safe, np.sqrt(v_obs * v_obs + 2 * decel[i] * max(room, 0.0)))
                    break
    v_cmd, brake = v_des, decel[i]  # comfortable braking, unless something is in the way
    if v_safe < v_cmd:
        v_cmd, brake = v_safe, 2 * decel[i]
    if is_vehicle[i]:  # slow down for the sharpest curve within ~3 s
        k0 = start[i] + min(int(u[i] / STEP), n[i] - 1)
        k1 = start[i] + min(int((u[i] + 3 * v[i] + 5.0) / STEP), n[i] - 1)
        kappa = 0.0
        for k in range(max(k0, start[i]), k1 + 1):
            kappa = max(kappa, curv[k])
        if kappa > 1e-6:
            v_cmd = min(v_cmd, np.sqrt(_LATERAL_ACCEL / kappa))
    return v_cmd, brake


@numba.njit(cache=True)
def _simulate(xy, curv, start, n, u0, half_l, half_w, is_vehicle, yield_reach, v_des, accel,
              decel, look, gap0, dt):
    k_agents, n_steps = v_des.shape
    u = np.empty((k_agents, n_steps + 1))
    v = np.zeros((k_agents, n_steps + 1))
    u[:, 0] = u0
    v[:, 0] = v_des[:, 0]  # start in motion: traffic that was already flowing
    pos, hd, vel = np.empty((k_agents, 2)), np.empty((k_agents, 2)), np.empty((k_agents, 2))
    ahead = np.empty((int((max(look.max(), yield_reach.max()) + half_l.max()) / 0.5) + 2, 2))
    cmd, brake = np.empty(k_agents), np.empty(k_agents)
    for _ in range(4):  # start no faster than is safe: settle the initial speeds together
        _poses(xy, start, n, u[:, 0], v[:, 0], pos, hd, vel)
        for i in range(k_agents):
            cmd[i], brake[i] = _command(i, xy, curv, start, n, u[:, 0], v[:, 0], v_des[i, 0], pos, hd,
                                        vel, half_l, half_w, is_vehicle, yield_reach, decel, look, gap0, ahead)
        v[:, 0] = np.minimum(v[:, 0], cmd)
    for t in range(n_steps):
        _poses(xy, start, n, u[:, t], v[:, t], pos, hd, vel)
        for i in range(k_agents):
            cmd[i], brake[i] = _command(i, xy, curv, start, n, u[:, t], v[:, t], v_des[i, t], pos, hd,
                                        vel, half_l, half_w, is_vehicle, yield_reach, decel, look, gap0, ahead)
        for i in range(k_agents):
            dv = min(max(cmd[i] - v[i, t], -brake[i] * dt), accel[i] * dt)
            v[i, t + 1] = max(v[i, t] + dv, 0.0)
            u[i, t + 1] = u[i, t] + 0.5 * (v[i, t] + v[i, t + 1]) * dt
    return u, v


def simulate(agents, num_steps, dt):
    """Integrate all agents together; returns arc length ``u`` and speed ``v``, both
    ``(K, num_steps + 1)``."""
    if not agents:
        return np.zeros((0, num_steps + 1)), np.zeros((0, num_steps + 1))
    for a in agents:
        if a.speed is None or a.speed.shape[0] < num_steps:
            raise ValueError(f'agent {a.cls} needs a speed profile of {num_steps} steps')
    xy = np.concatenate([a.path.xy for a in agents])
    curv = np.concatenate([a.path.curvature for a in agents])
    n = np.array([a.path.xy.shape[0] for a in agents], np.int64)
    start = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)
    cfg = [MOTION[a.cls] for a in agents]
    reach = np.array([(_YIELD_REACH.get(a.cls, _YIELD_REACH_VEHICLE) if a.yield_predicted else 0.0)
                      for a in agents])
    return _simulate(
        xy, curv, start, n, np.array([a.u0 for a in agents], np.float64),
        np.array([a.size[0] / 2 for a in agents]), np.array([a.size[1] / 2 for a in agents]),
        np.array([a.is_vehicle for a in agents]), reach,
        np.stack([a.speed[:num_steps] for a in agents]),
        np.array([c['accel'] for c in cfg]), np.array([c['decel'] for c in cfg]),
        np.array([c['look'] for c in cfg]), np.array([c['gap'] for c in cfg]), float(dt))
