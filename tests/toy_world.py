"""A tiny in-memory FrameDataset for the tracking tests: boxes moving at constant velocity,
points sampled inside each box plus a flat ground, deterministic from a seed."""
import numpy as np

from pcdet_sot.datasets.frame_dataset import FrameDataset
from pcdet_sot.datasets.tracklets import build_tracklets


class ToyFrames(FrameDataset):
    CATEGORIES = {'Car': ('Car',), 'Pedestrian': ('Pedestrian',), 'All': ('Car', 'Pedestrian')}
    SIZES = {'Car': (4.0, 1.8, 1.5), 'Pedestrian': (0.8, 0.7, 1.8)}

    def __init__(self, num_sequences=2, objects_per_sequence=3, num_frames=8, seed=0, empty_frames=()):
        rng = np.random.default_rng(seed)
        self._ann, self._frames, self._points = {}, {}, {}
        self.empty_frames = set(empty_frames)
        for s in range(num_sequences):
            seq = f'{s:04d}'
            rows = []
            for k in range(objects_per_sequence):
                name = 'Car' if k % 2 == 0 else 'Pedestrian'
                size = np.array(self.SIZES[name])
                start = rng.uniform(-15, 15, 2)
                vel = rng.uniform(-0.6, 0.6, 2) * (1.0 if name == 'Car' else 0.3)
                heading = float(np.arctan2(vel[1], vel[0]))
                first = int(rng.integers(0, 2))
                length = int(rng.integers(num_frames // 2, num_frames - first + 1))
                for f in range(first, first + length):
                    xy = start + vel * f
                    rows.append((f, k, name, [xy[0], xy[1], size[2] / 2 - 1.7, *size, heading]))
            frames = np.array([r[0] for r in rows])
            self._ann[seq] = dict(frames=frames, obj_ids=np.array([r[1] for r in rows]),
                                  names=np.array([r[2] for r in rows]),
                                  boxes=np.array([r[3] for r in rows], dtype=np.float64))
            self._frames[seq] = sorted(set(frames.tolist()))
            for f in self._frames[seq]:
                boxes = self._ann[seq]['boxes'][frames == f]
                self._points[(seq, f)] = self._scan(boxes, rng)

    @staticmethod
    def _scan(boxes, rng):
        ground = np.c_[rng.uniform(-25, 25, (600, 2)), np.full(600, -1.7), rng.uniform(0, 1, 600)]
        parts = [ground]
        for box in boxes:
            local = rng.uniform(-0.5, 0.5, (150, 3)) * box[3:6]
            c, s = np.cos(box[6]), np.sin(box[6])
            world = np.c_[local[:, 0] * c - local[:, 1] * s + box[0],
                          local[:, 0] * s + local[:, 1] * c + box[1], local[:, 2] + box[2]]
            parts.append(np.c_[world, rng.uniform(0, 1, 150)])
        return np.concatenate(parts).astype(np.float32)

    @property
    def sequences(self):
        return sorted(self._ann)

    def frame_ids(self, seq):
        return self._frames[seq]

    def get_annotations(self, seq):
        return self._ann[seq]

    def get_points(self, seq, frame):
        if (seq, frame) in self.empty_frames:
            return np.zeros((0, 4), dtype=np.float32)
        return self._points[(seq, frame)]


def toy_tracklets(frames, category='All'):
    return build_tracklets(frames, category)


def toy_world(num_sequences, seed, objects_per_sequence=3, num_frames=8):
    """``(ToyFrames, its tracklets of every category)``."""
    frames = ToyFrames(num_sequences=num_sequences, objects_per_sequence=objects_per_sequence,
                       num_frames=num_frames, seed=seed)
    return frames, toy_tracklets(frames)
