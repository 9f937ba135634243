# KITTI tracking Car on the KITTI replay (tools/make_replay.py: the real label_02 files, scans
# rendered by the built-in LiDAR), at the small models' resolution: 0.2 m pillars, a 32 x 32
# map over the +-3.2 m search area. Every test tracklet is evaluated (KITTI's protocol).
_BASE_CONFIG_: kitti_tracking_car.yaml
DATA_PATH: data/kitti_replay/training
DATA_PROCESSOR:
  VOXEL_SIZE: [0.2, 0.2, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
