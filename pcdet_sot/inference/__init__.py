"""Inference and deployment: how the online tracker runs its network.

- :mod:`.runner`: the PyTorch runner and its fast path (``TEST.FAST_PATH``);
- :mod:`.pfn`: the eval-time PFN (BatchNorm folded, valid points only / dense);
- :mod:`.quantize`: int8 dynamic quantization of the Linear layers (``TEST.FAST_PATH.PRECISION: int8``);
- :mod:`.onnx_export`: ONNX export for a fixed pillar budget (``tools/export_onnx.py``);
- :mod:`.onnx_runner`: the ONNX Runtime runner (``TEST.BACKEND: onnx``).

Config keys of the ``TEST`` section read here: ``BACKEND`` (``torch``, default, or ``onnx``),
``FAST_PATH`` (see :mod:`.runner`), ``ONNX_FILE`` (an exported ``.onnx``; default: export the
model in memory when the tracker is built), ``ONNX_THREADS`` (ONNX Runtime intra-op threads).
"""
BACKENDS = ('torch', 'onnx')


def build_runner(cfg, model, device=None, backend=None):
    """The network runner of a full config (``cfg.TEST`` keys above) for ``model``."""
    test_cfg = cfg.get('TEST', None) or {}
    backend = backend or test_cfg.get('BACKEND', 'torch')
    if backend not in BACKENDS:
        raise ValueError(f"unknown inference backend '{backend}' (TEST.BACKEND); valid: {', '.join(BACKENDS)}")
    if backend == 'torch':
        from .runner import FastPathOptions, TorchRunner
        if model is None:
            raise ValueError('TEST.BACKEND torch needs a model (build it with pcdet_sot.tracking.builder.build_model)')
        return TorchRunner(model, FastPathOptions.from_config(test_cfg), device=device)

    import io

    from ..datasets.processor.pillarize import data_info_from_config
    from .onnx_export import export_onnx, voxel_shape
    from .onnx_runner import OnnxRunner

    source = test_cfg.get('ONNX_FILE', None)
    if source is None:
        if model is None:
            raise ValueError('TEST.BACKEND onnx without TEST.ONNX_FILE needs the model to export')
        buffer = io.BytesIO()
        export_onnx(model, cfg.DATA_CONFIG, buffer)
        source = buffer.getvalue()
    runner = OnnxRunner(source, num_threads=test_cfg.get('ONNX_THREADS', None))
    grid = ','.join(str(int(v)) for v in data_info_from_config(cfg.DATA_CONFIG)['grid_size'])
    if runner.metadata.get('pcdet_sot.grid_size') != grid:
        raise ValueError(f"ONNX model {test_cfg.get('ONNX_FILE')} was exported for grid "
                         f"{runner.metadata.get('pcdet_sot.grid_size')}, the config's grid is {grid}")
    shape = voxel_shape(cfg.DATA_CONFIG, runner.pillar_budget)
    if runner.voxel_shape != shape:
        raise ValueError(f"ONNX model {test_cfg.get('ONNX_FILE')} takes pillars of {runner.voxel_shape[1:]} (points, "
                         f"features), the config feeds {shape[1:]} (DATA_PROCESSOR.MAX_POINTS_PER_VOXEL, "
                         f"NUM_POINT_FEATURES): export it again with tools/export_onnx.py")
    return runner
