"""A tiny synthetic KITTI-format dataset and a config that points the small Car model at it
(shared by the tool tests; a few seconds to make)."""
import importlib.util
import textwrap
from pathlib import Path

from pcdet_sot.config import ROOT_DIR

NUM_SEQUENCES, NUM_FRAMES = 3, 16


def make_tiny_dataset(root):
    """Sequences 0-1 train, 2 test; returns ``(data_dir, cfg_file)``."""
    from pcdet_sot.datasets.synthetic import generate_dataset

    root = Path(root)
    generate_dataset(root / 'synthetic', num_sequences=NUM_SEQUENCES, num_frames=NUM_FRAMES, seed=0)
    data_dir = root / 'synthetic' / 'training'
    cfg_dir = root / 'cfgs' / 'tiny_models'
    cfg_dir.mkdir(parents=True)
    base = ROOT_DIR / 'cfgs' / 'synthetic_models' / 'pillartrack_small_car.yaml'
    cfg_file = cfg_dir / 'tiny_car.yaml'
    cfg_file.write_text(textwrap.dedent(f"""\
        _BASE_CONFIG_: {base}
        DATA_CONFIG:
          DATA_PATH: {data_dir}
          SPLITS: {{train: [0, 1], val: [2], test: [2]}}
        OPTIMIZATION:
          BATCH_SIZE_PER_GPU: 2
          NUM_EPOCHS: 2
          DECAY_STEP_LIST: [1]
        """))
    return data_dir, cfg_file

