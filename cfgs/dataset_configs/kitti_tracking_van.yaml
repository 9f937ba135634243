_BASE_CONFIG_: cfgs/dataset_configs/kitti_tracking.yaml
CATEGORY: Van
POINT_CLOUD_RANGE: [-6.4, -6.4, -3.0, 6.4, 6.4, 1.0]   # 160 x 160 pillars
SEARCH_OFFSET: [3.2, 3.2]
DATA_PROCESSOR:
  VOXEL_SIZE: [0.08, 0.08, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
