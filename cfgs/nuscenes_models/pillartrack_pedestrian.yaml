# Search ranges other than Car's are not given by the paper: +-1.2 m like KITTI Pedestrian (32 x 32).
_BASE_CONFIG_: pillartrack_base.yaml
DATA_CONFIG:
  CATEGORY: pedestrian
  POINT_CLOUD_RANGE: [-1.2, -1.2, -5.0, 1.2, 1.2, 3.0]
  SEARCH_OFFSET: [0.6, 0.6]
  DATA_PROCESSOR:
    MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
MODEL:
  HEAD:
    NUM_PROPOSALS: 32
    LOSS_CONFIG:
      CODE_WEIGHTS: [1.5, 1.5, 1.5, 1.0, 1.0]
