# KITTI tracking Car on the built-in synthetic data (tools/make_synthetic.py), at the small
# models' resolution: 0.2 m pillars, a 32 x 32 map over the +-3.2 m search area.
_BASE_CONFIG_: kitti_tracking_car.yaml
DATA_PATH: data/synthetic_kitti/training
# The synthetic labeller annotates objects no ray reaches (KITTI's annotators label what they
# see), so as on nuScenes a test tracklet needs a LiDAR point in its first box.
EVAL_MIN_FIRST_BOX_POINTS: 1
DATA_PROCESSOR:
  VOXEL_SIZE: [0.2, 0.2, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
