# SMAT (Cui et al., RAL 2022), the baseline: PFE + PVTv2 [3, 4, 6, 3] + CrossFPN + set-prediction head.
# Class-independent; the per-class files (smat_{car,ped,van,cyc}.yaml) add DATA_CONFIG and the
# class differences of the head. The head's defaults here are Car's.
MODEL:
  NAME: SMAT

  VFE:
    NAME: PillarVFE
    WITH_DISTANCE: False
    USE_ABSLOTE_XYZ: True         # OpenPCDet's spelling; USE_ABSOLUTE_XYZ is accepted too
    USE_NORM: True
    NUM_FILTERS: [64]
    ACTIVATION: LeakyReLU         # the paper's PFN; ReLU with MASK_PADDED_SLOTS False: OpenPCDet's PillarVFE
    MASK_PADDED_SLOTS: True       # padded point slots out of the BatchNorm statistics and the max (docs/plugins.md)

  MAP_TO_BEV:
    NAME: PointPillarScatter
    NUM_BEV_FEATURES: 64

  BACKBONE_2D:
    NAME: PVTv2Siamese            # one set of weights for the template and the search map
    DEPTHS: [3, 4, 6, 3]
    EMBED_DIMS: [64, 128, 320, 512]
    NUM_HEADS: [1, 2, 5, 8]
    MLP_RATIOS: [8, 8, 4, 4]
    SR_RATIOS: [8, 4, 2, 1]
    PATCH_SIZE: [7, 3, 3, 3]
    PATCH_STRIDE: [4, 2, 2, 2]
    DROP_PATH_RATE: 0.1

  NECK:
    NAME: CrossFPN
    NUM_CHANNELS: 256
    NUM_HEADS: 8
    FFN_DIM: 256
    DROPOUT: 0.0
    USE_POS_EMBED: True

  HEAD:
    NAME: SetPredictionHead
    HIDDEN_DIM: 256
    NUM_HEADS: 8
    FFN_DIM: 2048
    NUM_ENCODER_LAYERS: 8
    NUM_DECODER_LAYERS: 8
    DROPOUT: 0.1
    NUM_PROPOSALS: 64             # Car 64, Pedestrian 32, Cyclist / Van 48
    SCORE_THRESH: 0.0
    MATCHER:
      CLS_COST: 2.0
      CENTER_COST: 5.0
      ANGLE_COST: 2.0             # Car / Pedestrian 2, Cyclist / Van 1
    LOSS_CONFIG:
      CLS_WEIGHT: 2.0
      REG_WEIGHT: 5.0
      CODE_WEIGHTS: [1.0, 1.0, 1.5, 1.0, 1.0]   # x, y, z, sin, cos; Pedestrian [1.5, 1.5, 1.5, 1, 1]
      FOCAL_ALPHA: 0.25
      FOCAL_GAMMA: 2.0
      ENCODER_AUX_WEIGHT: 1.0

OPTIMIZATION:
  BATCH_SIZE_PER_GPU: 16
  NUM_EPOCHS: 72
  OPTIMIZER: adamw
  LR: 0.0001
  WEIGHT_DECAY: 0.05
  DECAY_STEP_LIST: [63, 69]
  LR_DECAY: 0.1
  GRAD_NORM_CLIP: 10

TEST:
  TEMPLATE_MODE: first_and_previous
  MAX_TEMPLATES: 16               # template mode all: the first crop and the latest 15 (memory stays bounded)
  MOTION_MODEL: none              # none: search at the previous box (paper); constant_velocity (pcdet_sot/tracking/motion.py)
  BACKEND: torch                  # torch, or onnx (ONNX Runtime; see pcdet_sot/inference/__init__.py)
  ONNX_FILE: null                 # tools/export_onnx.py output; null: export in memory when the tracker is built
  ONNX_THREADS: null              # ONNX Runtime intra-op threads (null: its default)
  FAST_PATH:                      # pcdet_sot/inference/runner.py; docs/benchmarks.md has each step's gain
    SPARSE_VFE: True              # PFN on the valid points only, not the padded slots (float rounding)
    CACHE_TEMPLATE: True          # exact; reuses template features while the template is unchanged
    PRECISION: fp32               # fp32; bf16: autocast of neck and head, refused on a CPU without AVX512-BF16 / AMX,
                                  # which emulates it (~10x slower: pcdet_sot/utils/cpu_features.py); int8: dynamic
                                  # quantization of the Linear layers of backbone, neck and head (CPU only, a copy of
                                  # the model; the head's box / class output layers stay fp32), refused on an x86 CPU
                                  # without AVX2, a warning without VNNI; bf16 and int8: faster, not exact, no graphs
    STACK_BRANCHES: True          # template and search through the branch modules as one batch (float rounding)
    DENSE_ENGINE: mixed           # backbone and neck + head as graphs: mixed (ONNX Runtime for one tracker's frame, the
                                  # fastest at batch 1 here: docs/benchmarks.md, Tracker speed; TorchScript, oneDNN-
                                  # fused, for larger batches and on a GPU), torchscript, onnxruntime, eager
    BATCH_THREADS: 0              # chunks of a batch run at once on their own threads; 0: torch's thread count, 1: off
