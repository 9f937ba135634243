_BASE_CONFIG_: cfgs/dataset_configs/kitti_tracking.yaml
CATEGORY: Car
POINT_CLOUD_RANGE: [-3.2, -3.2, -3.0, 3.2, 3.2, 1.0]   # 64 x 64 pillars
SEARCH_OFFSET: [1.6, 1.6]
DATA_PROCESSOR:
  VOXEL_SIZE: [0.1, 0.1, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 10240, test: 10240}
