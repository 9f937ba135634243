# PillarTrack on nuScenes: the KITTI model with the paper's nuScenes pillars ([0.075, 0.075, 8] m,
# z [-5, 3]). Per-class files set CATEGORY, the search range and the head's class settings.
_BASE_CONFIG_: cfgs/kitti_models/pillartrack_base.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/nuscenes_tracking.yaml
