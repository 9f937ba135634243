"""Dynamic int8 quantization of a tracker network's Linear layers (``TEST.FAST_PATH.PRECISION: int8``).

:func:`quantize_linear_int8` returns a quantized *copy* of the model (the caller's model keeps its
float layers): every ``nn.Linear`` of the chosen top-level modules becomes a
``torch.ao.nn.quantized.dynamic.Linear`` (``torch.ao.quantization.quantize_dynamic``, qint8
weights per tensor, the activations quantized per call from their range, fp32 in and out; the
x86 / fbgemm engine uses the avx512_vnni int8 dot products). Convolutions, attention, norms and
activations stay fp32.

Layers a module lists in its ``fp32_output_layers()`` (the set-prediction head: the last box
regression and the class-logit Linear layers, see
:meth:`pcdet_sot.models.heads.SetPredictionHead.fp32_output_layers`) stay fp32: in int8 their
rounding reaches the box coordinates and the query scores directly.
"""
import copy
import warnings

import torch
import torch.nn as nn


def fp32_output_layers(model):
    """The ids of the layers that the modules of ``model`` keep in fp32 (their ``fp32_output_layers()``)."""
    keep = set()
    for module in model.modules():
        if hasattr(module, 'fp32_output_layers'):
            keep.update(id(layer) for layer in module.fp32_output_layers())
    return keep


def int8_linear_names(model, module_names=None):
    """Dotted names of the ``nn.Linear`` layers of ``model`` that int8 applies to: those under the
    top-level children ``module_names`` (None: the whole model) that are not fp32 output layers."""
    keep = fp32_output_layers(model)
    roots = None if module_names is None else tuple(module_names)
    names = []
    for name, module in model.named_modules():
        if type(module) is not nn.Linear or id(module) in keep:
            continue
        if roots is None or name.split('.')[0] in roots:
            names.append(name)
    return names


def quantize_linear_int8(model, module_names=None):
    """A deep copy of ``model`` (eval mode) with the layers of :func:`int8_linear_names` int8
    dynamically quantized; ``model`` is left as it is.

    Raises ValueError when none of ``module_names`` has a Linear layer to quantize (int8 would
    silently do nothing).
    """
    names = int8_linear_names(model, module_names)
    if not names:
        where = ', '.join(module_names) if module_names is not None else 'the model'
        raise ValueError(f'TEST.FAST_PATH.PRECISION int8: no nn.Linear layer to quantize in {where}')
    quantized = copy.deepcopy(model).eval()
    with warnings.catch_warnings():
        # torch.ao.quantization (eager-mode dynamic quantization) announces on import and on every
        # call that it is deprecated in favour of torchao (not installed here), and its quantized
        # weight creation that quantized tensors are; it works in the installed torch (2.13). Only
        # these two notices are silenced, and only around this call.
        warnings.filterwarnings('ignore', message=r'torch\.ao\.quantization is deprecated',
                                category=DeprecationWarning)
        warnings.filterwarnings('ignore', message=r'torch\.quantize_per_tensor, torch\.quantize_per_channel and '
                                r'other quantized tensor creation functions', category=UserWarning)
        from torch.ao.quantization import default_dynamic_qconfig, quantize_dynamic
        quantize_dynamic(quantized, {name: default_dynamic_qconfig for name in names}, dtype=torch.qint8,
                         inplace=True)
    return quantized
