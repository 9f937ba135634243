_BASE_CONFIG_: cfgs/dataset_configs/kitti_tracking.yaml
CATEGORY: Pedestrian
POINT_CLOUD_RANGE: [-1.2, -1.2, -3.0, 1.2, 1.2, 1.0]   # 160 x 160 pillars
SEARCH_OFFSET: [0.6, 0.6]
DATA_PROCESSOR:
  VOXEL_SIZE: [0.015, 0.015, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
