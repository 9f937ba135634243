# Search ranges other than Car's are not given by the paper: +-4.8 m (128 x 128).
_BASE_CONFIG_: pillartrack_base.yaml
DATA_CONFIG:
  CATEGORY: truck
  POINT_CLOUD_RANGE: [-4.8, -4.8, -5.0, 4.8, 4.8, 3.0]
  SEARCH_OFFSET: [1.2, 1.2]
  DATA_PROCESSOR:
    MAX_NUMBER_OF_VOXELS: {train: 10240, test: 10240}
MODEL:
  HEAD:
    NUM_PROPOSALS: 48
    MATCHER:
      ANGLE_COST: 1.0
