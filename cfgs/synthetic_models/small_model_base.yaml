# MODEL-section overrides that shrink a KITTI model to train on a 2-core CPU in minutes
# (included as MODEL: {_BASE_CONFIG_: small_model_base.yaml}). Depths, MLP ratios, VFE type and
# the head's class settings stay those of the model it is applied to.
VFE:
  NUM_FILTERS: [32]
MAP_TO_BEV:
  NUM_BEV_FEATURES: 32
BACKBONE_2D:
  EMBED_DIMS: [32, 64, 128, 256]
  NUM_HEADS: [1, 2, 4, 8]
NECK:
  NUM_CHANNELS: 64
  NUM_HEADS: 4
  FFN_DIM: 128
HEAD:
  HIDDEN_DIM: 64
  NUM_HEADS: 4
  FFN_DIM: 256
  NUM_ENCODER_LAYERS: 2
  NUM_DECODER_LAYERS: 2
  DROPOUT: 0.0
  NUM_PROPOSALS: 16
