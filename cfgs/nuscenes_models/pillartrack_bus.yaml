# Search ranges other than Car's are not given by the paper: +-6.0 m (160 x 160), like KITTI Van's.
_BASE_CONFIG_: pillartrack_base.yaml
DATA_CONFIG:
  CATEGORY: bus
  POINT_CLOUD_RANGE: [-6.0, -6.0, -5.0, 6.0, 6.0, 3.0]
  SEARCH_OFFSET: [1.5, 1.5]
  DATA_PROCESSOR:
    MAX_NUMBER_OF_VOXELS: {train: 10240, test: 10240}
MODEL:
  HEAD:
    NUM_PROPOSALS: 48
    MATCHER:
      ANGLE_COST: 1.0
