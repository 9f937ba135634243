"""Training: optimizer and LR schedule from the OPTIMIZATION config, and the epoch loop."""
from .optimization import build_optimizer, build_scheduler  # noqa: F401
from .train_loop import train_model, train_one_epoch  # noqa: F401
