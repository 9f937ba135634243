"""Tracklets: one per (sequence, object id), built from labels only (no points read)."""
from dataclasses import dataclass, field

import numpy as np

LABEL_FIELDS = ('occluded', 'truncated')   # optional per-row keys of get_annotations a Tracklet keeps


@dataclass
class Tracklet:
    """Frames (sorted) where object ``obj_id`` of ``seq`` is labelled, with its LiDAR
    boxes ``(T, 7)``; ``category`` is the object's label name (e.g. ``'Van'``); ``occluded`` /
    ``truncated`` ``(T,)``: the label fields where the frame dataset gives them (KITTI), else None."""
    seq: str
    obj_id: int
    category: str
    frames: list
    boxes: np.ndarray = field(repr=False)
    occluded: np.ndarray = field(default=None, repr=False)
    truncated: np.ndarray = field(default=None, repr=False)

    def __len__(self):
        return len(self.frames)


def build_tracklets(frame_dataset, category):
    """All tracklets of ``category`` (a key of ``frame_dataset.CATEGORIES``, e.g. Car /
    Pedestrian / Van / Cyclist / All) in the split, ordered by sequence then object id."""
    names = frame_dataset.category_names(category)
    tracklets = []
    for seq in frame_dataset.sequences:
        ann = frame_dataset.get_annotations(seq)
        keep = np.flatnonzero(np.isin(ann['names'], names))
        if keep.size == 0:
            continue
        obj_ids, frames = ann['obj_ids'][keep], ann['frames'][keep]
        order = keep[np.lexsort((frames, obj_ids))]
        sorted_ids = ann['obj_ids'][order]
        starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
        for rows in np.split(order, starts[1:]):
            obj_frames = ann['frames'][rows]
            if np.any(obj_frames[1:] == obj_frames[:-1]):
                dup = obj_frames[1:][obj_frames[1:] == obj_frames[:-1]][0]
                raise ValueError(f"sequence {seq}: object {ann['obj_ids'][rows[0]]} is labelled "
                                 f"twice in frame {dup}")
            tracklets.append(Tracklet(seq=seq, obj_id=int(ann['obj_ids'][rows[0]]),
                                      category=str(ann['names'][rows[0]]),
                                      frames=[int(f) for f in obj_frames],
                                      boxes=np.asarray(ann['boxes'][rows], dtype=np.float64),
                                      **{key: np.asarray(ann[key])[rows] for key in LABEL_FIELDS if key in ann}))
    return tracklets
