"""Random pair batches with the exact batch_dict layout of docs/architecture.md.

Used by the model tests and ``tools/count_flops.py`` to run a network without a dataset.
"""
import numpy as np
import torch


def random_branch(data_info, pillars_per_sample, max_points, rng, device=None):
    """One branch dict: ``voxels`` (M, P, C), ``voxel_num_points`` (M,), ``voxel_coords`` (M, 4),
    ``batch_size``. ``pillars_per_sample`` is a list (its length is B); each sample gets that
    many distinct random pillars, each with 1..max_points points inside it."""
    nx, ny = int(data_info['grid_size'][0]), int(data_info['grid_size'][1])
    vsize = np.asarray(data_info['voxel_size'], dtype=np.float64)
    pmin = np.asarray(data_info['point_cloud_range'], dtype=np.float64)[:3]
    num_feat = int(data_info['num_point_features'])
    voxels, nums, coords = [], [], []
    for b, count in enumerate(pillars_per_sample):
        if count > nx * ny:
            raise ValueError(f"{count} pillars do not fit a {nx} x {ny} grid")
        cells = rng.choice(nx * ny, size=count, replace=False)
        iy, ix = cells // nx, cells % nx
        num = rng.integers(1, max_points + 1, size=count)
        vox = np.zeros((count, max_points, num_feat), dtype=np.float32)
        u = rng.random((count, max_points, 3))
        xyz = pmin + (np.stack([ix, iy, np.zeros_like(ix)], axis=1)[:, None, :] + u) * vsize
        vox[..., :3] = xyz
        if num_feat > 3:
            vox[..., 3:] = rng.random((count, max_points, num_feat - 3))
        vox[np.arange(max_points)[None] >= num[:, None]] = 0.0
        voxels.append(vox)
        nums.append(num)
        coords.append(np.stack([np.full(count, b), np.zeros(count, dtype=np.int64), iy, ix], axis=1))
    return {
        'voxels': torch.as_tensor(np.concatenate(voxels), device=device),
        'voxel_num_points': torch.as_tensor(np.concatenate(nums).astype(np.int32), device=device),
        'voxel_coords': torch.as_tensor(np.concatenate(coords).astype(np.int32), device=device),
        'batch_size': len(pillars_per_sample),
    }


def random_pair_batch(data_info, batch_size=1, num_pillars=32, max_points=8, seed=0, device=None,
                      gt_boxes=None):
    """A pair batch with random template/search pillars, ``template_size``, ``search_center``
    and ``gt_boxes`` (B, 7): by default a box at a random spot of the inner half of the range,
    sized like a car scaled to the range."""
    rng = np.random.default_rng(seed)
    pcr = np.asarray(data_info['point_cloud_range'], dtype=np.float64)
    extent = pcr[3:] - pcr[:3]
    if gt_boxes is None:
        centre = pcr[:3] + extent * (0.25 + 0.5 * rng.random((batch_size, 3)))
        size = np.tile(extent[:2] * np.array([0.6, 0.28]), (batch_size, 1))
        height = np.full((batch_size, 1), 0.4 * extent[2])
        heading = rng.uniform(-np.pi, np.pi, (batch_size, 1))
        gt_boxes = np.concatenate([centre, size, height, heading], axis=1)
    gt_boxes = torch.as_tensor(np.asarray(gt_boxes, dtype=np.float32), device=device)
    counts = [num_pillars] * batch_size
    return {
        'batch_size': batch_size,
        'template': random_branch(data_info, counts, max_points, rng, device),
        'search': random_branch(data_info, counts, max_points, rng, device),
        'template_size': gt_boxes[:, 3:6].clone(),
        'search_center': torch.zeros(batch_size, 3, device=device),
        'gt_boxes': gt_boxes,
    }
