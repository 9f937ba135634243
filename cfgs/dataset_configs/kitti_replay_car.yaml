# KITTI tracking Car on the KITTI replay (tools/make_replay.py: the real label_02 files, scans
# rendered by the built-in LiDAR), at the small models' resolution: 0.2 m pillars, a 32 x 32
# map over the +-3.2 m search area. Every test tracklet is evaluated (KITTI's protocol).
_BASE_CONFIG_: kitti_tracking_car.yaml
DATA_PATH: data/kitti_replay/training
DATA_PROCESSOR:
  VOXEL_SIZE: [0.2, 0.2, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
# The search frame at the previous box's z (the z range moves with the car, and a road that climbs
# no longer cuts it), with +-0.4 m of z jitter in the training pairs: chosen on the validation
# split, docs/benchmarks.md "KITTI replay: training levers" (tools/bench/bench_levers.py).
SEARCH_FRAME_Z: previous_box
POINT_CLOUD_RANGE: [-3.2, -3.2, -2.0, 3.2, 3.2, 2.0]
SEARCH_OFFSET: [1.6, 1.6, 0.4]
