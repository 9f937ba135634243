# OPTIMIZATION-section settings of the small synthetic models (included as
# OPTIMIZATION: {_BASE_CONFIG_: small_optimization_base.yaml}); the rest is the KITTI model's.
BATCH_SIZE_PER_GPU: 8
NUM_EPOCHS: 20
LR: 0.0005
DECAY_STEP_LIST: [16, 19]
