# Waymo Open Dataset as OpenPCDet prepares it (its waymo_processed_data_v0_5_0/<sequence>/
# <sequence>.pkl infos and NNNN.npy scans, ImageSets/{train,val}.txt), read through OpenPCDet's own
# WaymoDataset: OpenPCDet must be importable (pip install -e <its checkout>). docs/plugins.md.
DATASET: OpenPCDetFrameDataset
DATA_PATH: data/waymo                    # OpenPCDet's root_path; relative to the repository root unless absolute
CATEGORY: Vehicle                        # Vehicle / Pedestrian / Cyclist / All
DATA_SPLIT: {train: train, test: test}   # OpenPCDet's two modes; OPENPCDET_DATASET.CONFIG.DATA_SPLIT names their files
EVAL_MIN_FIRST_BOX_POINTS: 1             # as on nuScenes: a test tracklet needs a LiDAR point in its first box

OPENPCDET_DATASET:
  CLASS: pcdet.datasets.WaymoDataset
  CLASS_NAMES: [Vehicle, Pedestrian, Cyclist]
  INFOS_ATTRIBUTE: infos                 # the per-frame info list of the built dataset
  INFO_KEYS:                             # dotted paths into one info
    SEQUENCE: point_cloud.lidar_sequence
    FRAME: point_cloud.sample_idx
    OBJ_IDS: annos.obj_ids
    BOXES: annos.gt_boxes_lidar
    NAMES: annos.name
  LIDAR_ARGS: [point_cloud.lidar_sequence, point_cloud.sample_idx]   # get_lidar(sequence_name, sample_idx)
  CONFIG:                                # WaymoDataset's own dataset_cfg: the keys its constructor reads
    PROCESSED_DATA_TAG: waymo_processed_data_v0_5_0
    DATA_SPLIT: {train: train, test: val}
    SAMPLED_INTERVAL: {train: 1, test: 1}
    POINT_CLOUD_RANGE: [-75.2, -75.2, -2, 75.2, 75.2, 4]
    POINT_FEATURE_ENCODING:
      encoding_type: absolute_coordinates_encoding
      used_feature_list: [x, y, z, intensity, elongation]
      src_feature_list: [x, y, z, intensity, elongation]
    DATA_PROCESSOR:
      - NAME: mask_points_and_boxes_outside_range
        REMOVE_OUTSIDE_BOXES: True

# Search area: x, y relative to the search centre, z absolute in Waymo's vehicle frame (ground
# near z = 0). The template (box-canonical frame) is pillarized on the same grid.
POINT_CLOUD_RANGE: [-3.2, -3.2, -2.0, 3.2, 3.2, 4.0]
NUM_POINT_FEATURES: 4                    # x, y, z, tanh(intensity); Waymo's elongation is dropped

# Training pairs (10 Hz scans)
SEARCH_OFFSET: [1.6, 1.6]
TEMPLATE_FRAME_RANGE: 5
TEMPLATE_SCALE: 1.0
TEMPLATE_OFFSET: 0.0
RESAMPLE_POINTS_THRESHOLD: 20

DATA_AUGMENTOR:                          # search area only, training only
  DISABLE_AUG_LIST: []
  AUG_CONFIG_LIST:
    - NAME: random_flip_y
      PROBABILITY: 0.5
    - NAME: random_rotation
      ROT_RANGE: [-0.78539816, 0.78539816]
    - NAME: random_scaling
      SCALE_RANGE: [0.95, 1.05]

DATA_PROCESSOR:
  VOXEL_SIZE: [0.1, 0.1, 6.0]
  MAX_POINTS_PER_VOXEL: 32
  MAX_NUMBER_OF_VOXELS: {train: 10240, test: 10240}
