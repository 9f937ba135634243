"""Points -> pillars (OpenPCDet voxel layout), numba on the CPU."""
import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _pillarize(points, range_min, voxel_size, grid, max_points, max_voxels):
    n, c = points.shape
    nx, ny, nz = grid[0], grid[1], grid[2]
    lookup = np.full(nx * ny * nz, -1, dtype=np.int32)
    point_voxel = np.full(n, -1, dtype=np.int32)
    coords = np.empty((min(n, max_voxels), 3), dtype=np.int32)
    m = 0
    for i in range(n):
        fx = (points[i, 0] - range_min[0]) / voxel_size[0]
        if not (fx >= 0 and fx < nx):
            continue
        fy = (points[i, 1] - range_min[1]) / voxel_size[1]
        if not (fy >= 0 and fy < ny):
            continue
        fz = (points[i, 2] - range_min[2]) / voxel_size[2]
        if not (fz >= 0 and fz < nz):
            continue
        ix, iy, iz = min(int(fx), nx - 1), min(int(fy), ny - 1), min(int(fz), nz - 1)
        cell = (iz * ny + iy) * nx + ix
        v = lookup[cell]
        if v < 0:
            if m >= max_voxels:
                continue
            v = m
            lookup[cell] = v
            coords[v, 0] = iz
            coords[v, 1] = iy
            coords[v, 2] = ix
            m += 1
        point_voxel[i] = v
    voxels = np.zeros((m, max_points, c), dtype=np.float32)
    num_points = np.zeros(m, dtype=np.int32)
    for i in range(n):
        v = point_voxel[i]
        if v < 0:
            continue
        k = num_points[v]
        if k < max_points:
            for j in range(c):
                voxels[v, k, j] = points[i, j]
            num_points[v] = k + 1
    return voxels, coords[:m].copy(), num_points


def compute_grid_size(point_cloud_range, voxel_size):
    """``(nx, ny, nz)``; the range must be a whole number of voxels along each axis."""
    pcr = np.asarray(point_cloud_range, dtype=np.float64).reshape(6)
    size = np.asarray(voxel_size, dtype=np.float64).reshape(3)
    if np.any(size <= 0) or np.any(pcr[3:] <= pcr[:3]):
        raise ValueError(f"invalid VOXEL_SIZE {size.tolist()} / POINT_CLOUD_RANGE {pcr.tolist()}")
    cells = (pcr[3:] - pcr[:3]) / size
    grid = np.round(cells).astype(np.int64)
    if np.any(np.abs(cells - grid) > 1e-4):
        raise ValueError(f"POINT_CLOUD_RANGE {pcr.tolist()} is not a whole number of VOXEL_SIZE "
                         f"{size.tolist()} voxels per axis ({cells.tolist()})")
    return grid


#: the DATA_CONFIG keys read here (pcdet_sot.config_schema)
PILLARIZE_KEYS = {'POINT_CLOUD_RANGE': [float], 'NUM_POINT_FEATURES': int,
                  'DATA_PROCESSOR': {'VOXEL_SIZE': [float], 'MAX_POINTS_PER_VOXEL': int,
                                     'MAX_NUMBER_OF_VOXELS': (int, {'train': int, 'test': int})}}


def data_info_from_config(data_config):
    """What the model builder needs: ``point_cloud_range (6,)``, ``voxel_size (3,)``,
    ``grid_size (3,)`` (nx, ny, nz), ``num_point_features``."""
    pcr = np.array(data_config.POINT_CLOUD_RANGE, dtype=np.float32)
    voxel_size = np.array(data_config.DATA_PROCESSOR.VOXEL_SIZE, dtype=np.float32)
    return dict(point_cloud_range=pcr, voxel_size=voxel_size,
                grid_size=compute_grid_size(data_config.POINT_CLOUD_RANGE,
                                            data_config.DATA_PROCESSOR.VOXEL_SIZE),
                num_point_features=int(data_config.get('NUM_POINT_FEATURES', 4)))


class Pillarizer:
    """``__call__(points (N, C))`` -> dict ``voxels (M, P, C) float32`` (zero padded),
    ``voxel_coords (M, 3) int32`` as (z, y, x), ``voxel_num_points (M,) int32``.

    Points outside the range are dropped; a pillar keeps its first ``max_points_per_voxel``
    points; at most ``max_number_of_voxels`` pillars are kept, in order of first appearance.
    With ``deterministic=False`` the points are shuffled first (with ``rng``), so the kept
    subset is random when a limit is hit.
    """

    def __init__(self, voxel_size, point_cloud_range, max_points_per_voxel, max_number_of_voxels,
                 deterministic=True):
        self.voxel_size = np.asarray(voxel_size, dtype=np.float64).reshape(3)
        self.point_cloud_range = np.asarray(point_cloud_range, dtype=np.float64).reshape(6)
        self.grid_size = compute_grid_size(self.point_cloud_range, self.voxel_size)
        self.max_points_per_voxel = int(max_points_per_voxel)
        self.max_number_of_voxels = int(max_number_of_voxels)
        if self.max_points_per_voxel < 1 or self.max_number_of_voxels < 1:
            raise ValueError(f"MAX_POINTS_PER_VOXEL ({max_points_per_voxel}) and "
                             f"MAX_NUMBER_OF_VOXELS ({max_number_of_voxels}) must be >= 1")
        self.deterministic = deterministic

    @classmethod
    def from_config(cls, data_config, training):
        proc = data_config.DATA_PROCESSOR
        max_voxels = proc.MAX_NUMBER_OF_VOXELS
        if isinstance(max_voxels, dict):
            mode = 'train' if training else 'test'
            if mode not in max_voxels:
                raise KeyError(f"DATA_PROCESSOR.MAX_NUMBER_OF_VOXELS has no '{mode}' entry "
                               f"(has {', '.join(max_voxels)})")
            max_voxels = max_voxels[mode]
        return cls(proc.VOXEL_SIZE, data_config.POINT_CLOUD_RANGE, proc.MAX_POINTS_PER_VOXEL,
                   max_voxels, deterministic=not training)

    def __call__(self, points, rng=None):
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] < 3:
            raise ValueError(f"points must be (N, C>=3), got shape {points.shape}")
        points = np.ascontiguousarray(points, dtype=np.float32)
        if not self.deterministic and points.shape[0] > 1:
            rng = np.random.default_rng() if rng is None else rng
            points = points[rng.permutation(points.shape[0])]
        voxels, coords, num_points = _pillarize(points, self.point_cloud_range[:3], self.voxel_size,
                                                self.grid_size, self.max_points_per_voxel,
                                                self.max_number_of_voxels)
        return dict(voxels=voxels, voxel_coords=coords, voxel_num_points=num_points)
