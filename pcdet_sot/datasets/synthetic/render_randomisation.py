"""Seeded randomisation of the KITTI replay's render (``tools/make_replay.py --randomise_render``).

A network trained on replayed scans may learn the one renderer: the same range noise, dropout,
intensity model and street furniture in every sequence. With the flag on, every sequence draws
its own render from its seed (:func:`draw_render_params`), inside ranges that a real HDL-64E in a
real KITTI street stays in (the constants below, each with its reason); some of it is drawn again
per frame (:func:`frame_beam_mask`). Off, nothing here is used and the replay renders as it
always did. ``RenderParams()`` holds today's values: rendered with it, a sequence is the plain
render byte for byte (only its stamp says it went through here).
"""
import dataclasses

import numpy as np

from .replay_scenery import FURNITURE, SceneryMix
from .sensor import IntensityModel, LidarSpec

# (low, high) of each draw, uniform; the defaults (RenderParams()) lie inside every range
RANGE_NOISE = (0.01, 0.04)        # m, 1 sigma along the ray: HDL-64E datasheet < 2 cm, a worn unit twice that
RETURN_DROPOUT = (0.0, 0.10)      # share of returns lost at random: KITTI scans miss a few % (glass, dark paint)
DEAD_BEAMS = (0, 3)               # whole beams silent for a sequence, of 64: a failed laser/detector pair or two
BEAM_FLICKER = (0.0, 0.01)        # per frame, each beam's chance to be missing from that sweep (a lost packet)
INTENSITY_NOISE = (0.01, 0.06)    # Gaussian on intensities in [0, 1]: KITTI's rounding step is 0.01, above 0.06 is snow
INTENSITY_GAIN = (0.8, 1.2)       # unit-to-unit intensity calibration of HDL-64Es differs by about +-20 %
RANGE_FALLOFF = (0.2, 0.5)        # intensity lost at max range: the 0.35 of KITTI's range-intensity curve +-0.15
GRAZING_COS = (0.05, 0.2)         # incidence cosine below which returns weaken: smooth to rough surfaces
GROUND_REFLECTIVITY = (0.2, 0.4)  # asphalt at 905 nm, fresh and dark to old and light
BUILDING_CHANCE = (0.6, 0.95)     # share of lots holding a front: below 0.6 is open country, not KITTI's streets
WALL_SHARE = (0.05, 0.4)          # of the fronts, low walls/fences: inner city to walled residential streets
FRONT_GAP = (0.5, 2.0)            # scale of the 2-10 m gaps between fronts: terraced to detached houses
FURNITURE_SPACING = (0.6, 2.0)    # scale of the 6-20 m between lamps/trees/bushes/bins: busy to bare sidewalks
FURNITURE_WEIGHT = (0.5, 2.0)     # each kind's odds scaled by this, then renormalised: every kind stays, none rules

_SPEC = LidarSpec


@dataclasses.dataclass(frozen=True)
class RenderParams:
    """One sequence's render; the defaults are the plain replay's (sensor.py, replay_scenery.py)."""
    range_noise: float = _SPEC.range_noise
    return_dropout: float = _SPEC.dropout
    intensity_noise: float = _SPEC.intensity_noise
    dead_beams: tuple = ()             # beam indices (rows of LidarSpec.elevations_deg) silent all sequence
    beam_flicker: float = 0.0
    intensity: IntensityModel = IntensityModel()
    scenery: SceneryMix = SceneryMix()


def _uniform(rng, bounds):
    return float(rng.uniform(*bounds))


def draw_render_params(seed, seq, num_beams=64):
    """The render of sequence ``seq`` under dataset seed ``seed`` (its own stream of the
    sequence's seeded RNG: the scenery, paint and noise streams are left as they are)."""
    rng = np.random.default_rng([int(seed), int(seq), 3])
    sensor = dict(range_noise=_uniform(rng, RANGE_NOISE), return_dropout=_uniform(rng, RETURN_DROPOUT),
                  intensity_noise=_uniform(rng, INTENSITY_NOISE))
    n_dead = int(rng.integers(DEAD_BEAMS[0], DEAD_BEAMS[1] + 1))
    dead = tuple(sorted(int(b) for b in rng.choice(num_beams, size=min(n_dead, num_beams), replace=False)))
    intensity = IntensityModel(gain=_uniform(rng, INTENSITY_GAIN), range_falloff=_uniform(rng, RANGE_FALLOFF),
                               grazing_cos=_uniform(rng, GRAZING_COS),
                               ground_reflectivity=_uniform(rng, GROUND_REFLECTIVITY))
    weights = np.asarray(SceneryMix().furniture_mix) * rng.uniform(*FURNITURE_WEIGHT, size=len(FURNITURE))
    scenery = SceneryMix(building_chance=_uniform(rng, BUILDING_CHANCE), wall_share=_uniform(rng, WALL_SHARE),
                         front_gap=_uniform(rng, FRONT_GAP), furniture_spacing=_uniform(rng, FURNITURE_SPACING),
                         furniture_mix=tuple(float(w) for w in weights / weights.sum()))
    return RenderParams(**sensor, dead_beams=dead, beam_flicker=_uniform(rng, BEAM_FLICKER),
                        intensity=intensity, scenery=scenery)


def render_for(seed, seq, randomise, num_beams=64):
    """:class:`RenderParams` of a sequence when ``randomise``, else None (the plain render)."""
    return draw_render_params(seed, seq, num_beams) if randomise else None


def lidar_spec_for(params, spec=None):
    """``spec`` (default ``LidarSpec()``) with the drawn range noise, dropout and intensity noise."""
    spec = spec if spec is not None else LidarSpec()
    return dataclasses.replace(spec, range_noise=params.range_noise, dropout=params.return_dropout,
                               intensity_noise=params.intensity_noise)


def frame_beam_mask(params, seed, seq, frame, num_beams):
    """``(num_beams,)`` bool, the beams that return in ``frame``: all but the dead ones and those
    flickering out this sweep (a per-frame stream); None when every beam always returns."""
    if not params.dead_beams and params.beam_flicker <= 0:
        return None
    live = np.ones(num_beams, dtype=bool)
    live[list(params.dead_beams)] = False
    if params.beam_flicker > 0:
        live &= np.random.default_rng([int(seed), int(seq), 4, int(frame)]).random(num_beams) >= params.beam_flicker
    return live


def params_problems(params, num_beams=64):
    """Every drawn value outside its stated range, as sentences (empty: all inside)."""
    checks = [('range_noise', params.range_noise, RANGE_NOISE),
              ('return_dropout', params.return_dropout, RETURN_DROPOUT),
              ('intensity_noise', params.intensity_noise, INTENSITY_NOISE),
              ('number of dead_beams', len(params.dead_beams), DEAD_BEAMS),
              ('beam_flicker', params.beam_flicker, BEAM_FLICKER),
              ('intensity.gain', params.intensity.gain, INTENSITY_GAIN),
              ('intensity.range_falloff', params.intensity.range_falloff, RANGE_FALLOFF),
              ('intensity.grazing_cos', params.intensity.grazing_cos, GRAZING_COS),
              ('intensity.ground_reflectivity', params.intensity.ground_reflectivity, GROUND_REFLECTIVITY),
              ('scenery.building_chance', params.scenery.building_chance, BUILDING_CHANCE),
              ('scenery.wall_share', params.scenery.wall_share, WALL_SHARE),
              ('scenery.front_gap', params.scenery.front_gap, FRONT_GAP),
              ('scenery.furniture_spacing', params.scenery.furniture_spacing, FURNITURE_SPACING)]
    problems = [f'{name} {value} outside [{lo}, {hi}]' for name, value, (lo, hi) in checks if not lo <= value <= hi]
    if len(set(params.dead_beams)) != len(params.dead_beams) or \
            not all(0 <= b < num_beams for b in params.dead_beams):
        problems.append(f'dead_beams {params.dead_beams} are not distinct beams of {num_beams}')
    mix = np.asarray(params.scenery.furniture_mix)
    base = np.asarray(SceneryMix().furniture_mix)
    lo, hi = FURNITURE_WEIGHT
    if mix.shape != base.shape or abs(mix.sum() - 1) > 1e-9 or \
            ((mix / base).max() / (mix / base).min() > hi / lo * (1 + 1e-9)):
        problems.append(f'furniture_mix {tuple(mix)} is not the default mix reweighted by {FURNITURE_WEIGHT}')
    return problems
