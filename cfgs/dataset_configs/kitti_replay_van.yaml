# KITTI tracking Van on the KITTI replay (see kitti_replay_car.yaml): KITTI's +-6.4 m search area
# at 0.4 m pillars, a 32 x 32 map.
_BASE_CONFIG_: kitti_tracking_van.yaml
DATA_PATH: data/kitti_replay/training
DATA_PROCESSOR:
  VOXEL_SIZE: [0.4, 0.4, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
