_BASE_CONFIG_: cfgs/dataset_configs/kitti_tracking.yaml
CATEGORY: Cyclist
POINT_CLOUD_RANGE: [-1.6, -1.6, -3.0, 1.6, 1.6, 1.0]   # 128 x 128 pillars
SEARCH_OFFSET: [0.8, 0.8]
DATA_PROCESSOR:
  VOXEL_SIZE: [0.025, 0.025, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
