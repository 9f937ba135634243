"""Shrink a training checkpoint to an inference one: weights only, floats as float16.

    python tools/export_weights.py --ckpt output/.../ckpt/checkpoint_epoch_20.pth \
        --out checkpoints/synthetic/pillartrack_small_car.pth

This is how the checkpoints the repository ships (``checkpoints/``, read by tools/demo.py)
are made from runs of tools/train.py.
"""
import argparse

import torch

from pcdet_sot.utils.checkpoint import export_weights, load_checkpoint
from tool_utils import run_main

DTYPES = {'float16': torch.float16, 'bfloat16': torch.bfloat16, 'float32': torch.float32}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--ckpt', required=True, help='checkpoint written by tools/train.py')
    parser.add_argument('--out', required=True, help='inference checkpoint to write')
    parser.add_argument('--dtype', choices=list(DTYPES), default='float16')
    args = parser.parse_args(argv)
    out = export_weights(args.ckpt, args.out, DTYPES[args.dtype])
    state = load_checkpoint(out)
    size_mb = out.stat().st_size / 2 ** 20
    print(f"wrote {out} ({size_mb:.1f} MiB, epoch {state['epoch']}, {len(state['model_state'])} tensors, "
          f"{args.dtype})")
    return out


if __name__ == '__main__':
    run_main(main)
