# KITTI tracking Cyclist on the KITTI replay (see kitti_replay_car.yaml): KITTI's +-1.6 m search
# area at 0.1 m pillars, a 32 x 32 map.
_BASE_CONFIG_: kitti_tracking_cyc.yaml
DATA_PATH: data/kitti_replay/training
RESAMPLE_POINTS_THRESHOLD: 10   # as Pedestrian: a far cyclist holds few points
DATA_PROCESSOR:
  VOXEL_SIZE: [0.1, 0.1, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
