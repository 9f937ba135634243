"""Convolutions whose kernel tiles the map, run as matrix products that give tokens, and tokens
seen as a map again."""
import torch.nn.functional as F


def patch_conv(fmap, conv):
    """``conv`` (kernel = stride, no padding; a 1 x 1 conv among them) on ``fmap`` (B, C, H, W) as
    one matrix product over the non-overlapping patches -> tokens (B, H'W', C_out): the conv's
    result up to float rounding, without the per-call cost of a convolution primitive on small
    maps (docs/benchmarks.md), and already as the tokens the attention blocks take."""
    k = conv.kernel_size[0]
    if conv.kernel_size != (k, k) or conv.stride != (k, k) or any(conv.padding) or conv.groups != 1 \
            or conv.dilation != (1, 1):
        raise ValueError(f'patch_conv needs a square kernel = stride, no padding, groups or dilation; got {conv}')
    if k == 1:   # the map's cells are the patches
        return F.linear(fmap.flatten(2).transpose(1, 2), conv.weight.flatten(1), conv.bias)
    bsz = fmap.shape[0]
    # the map's sides as Python ints: a traced graph (one map size) then does no size arithmetic
    # for them, while the batch stays a size of the input (dynamic in the ONNX graphs)
    ch, height, width = (int(n) for n in fmap.shape[1:])
    patches = fmap.reshape(bsz, ch, height // k, k, width // k, k).permute(0, 2, 4, 1, 3, 5)
    return F.linear(patches.reshape(bsz, (height // k) * (width // k), ch * k * k), conv.weight.flatten(1), conv.bias)


def tokens_to_map(tokens, height, width):
    """Tokens (B, H*W, C), row-major, as the map (B, C, H, W): a channels-last view, no copy.
    ``height`` and ``width`` are Python ints and so is the width C read here, so a traced graph
    does no size arithmetic for them, while the batch stays a size of the input (dynamic in the
    ONNX graphs)."""
    return tokens.transpose(1, 2).reshape(tokens.shape[0], int(tokens.shape[2]), height, width)
