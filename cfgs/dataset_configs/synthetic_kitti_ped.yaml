# KITTI tracking Pedestrian on the built-in synthetic data, at the small models' resolution:
# 0.1 m pillars, a 32 x 32 map. The search area is +-1.6 m, not KITTI's +-1.2 m: the synthetic
# ego drives at 4-13 m/s, so in the LiDAR frame a pedestrian moves 0.57 m per scan (median;
# 0.98 m at the 99th percentile) against about 0.15 m in KITTI's pedestrian sequences. The
# training offsets follow (range / 4).
_BASE_CONFIG_: kitti_tracking_ped.yaml
DATA_PATH: data/synthetic_kitti/training
EVAL_MIN_FIRST_BOX_POINTS: 1    # see synthetic_kitti_car.yaml
POINT_CLOUD_RANGE: [-1.6, -1.6, -3.0, 1.6, 1.6, 1.0]
SEARCH_OFFSET: [0.8, 0.8]
RESAMPLE_POINTS_THRESHOLD: 10   # a pedestrian covers ~1 pillar per 2 points at 0.1 m; 20 rejects most pairs
DATA_PROCESSOR:
  VOXEL_SIZE: [0.1, 0.1, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
