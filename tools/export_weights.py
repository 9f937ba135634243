"""Shrink a training checkpoint to an inference one: weights only, floats as float16.

    python tools/export_weights.py --ckpt output/.../ckpt/checkpoint_epoch_20.pth \
        --out checkpoints/synthetic/pillartrack_small_car.pth

This is how the checkpoints the repository ships (``checkpoints/``, read by tools/demo.py)
are made from runs of tools/train.py. The exported file keeps the training checkpoint's
``model_identity`` (config name, class, MODEL hash); ``--cfg_file`` sets it from a config
instead (needed for checkpoints of older pcdet_sot versions, which have none). Exporting an
exported float16 file again with ``--dtype float16`` leaves its weights bitwise as they are.
"""
import argparse

import torch

from pcdet_sot.config import cfg_from_yaml_file, set_experiment_names
from pcdet_sot.utils.checkpoint import export_weights, load_checkpoint, model_identity
from tool_utils import run_main

DTYPES = {'float16': torch.float16, 'bfloat16': torch.bfloat16, 'float32': torch.float32}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--ckpt', required=True, help='checkpoint written by tools/train.py')
    parser.add_argument('--out', required=True, help='inference checkpoint to write')
    parser.add_argument('--dtype', choices=list(DTYPES), default='float16')
    parser.add_argument('--cfg_file', default=None, help='the model config the checkpoint was trained with')
    args = parser.parse_args(argv)
    identity = None
    if args.cfg_file is not None:
        identity = model_identity(set_experiment_names(cfg_from_yaml_file(args.cfg_file), args.cfg_file))
    out = export_weights(args.ckpt, args.out, DTYPES[args.dtype], identity=identity)
    state = load_checkpoint(out)
    size_mb = out.stat().st_size / 2 ** 20
    print(f"wrote {out} ({size_mb:.1f} MiB, epoch {state['epoch']}, {len(state['model_state'])} tensors, "
          f"{args.dtype}, {state['model_identity']})")
    return out


if __name__ == '__main__':
    run_main(main)
