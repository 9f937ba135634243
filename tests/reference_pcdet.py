"""The real OpenPCDet and Open3DSOT code of ../shared/reference, loaded at test time.

``../shared/reference/OpenPCDet`` holds OpenPCDet's ``pcdet/`` Python sources at a pinned
commit (its README and REVISION). Importing them on a CPU machine needs stand-ins for what such a
machine lacks, and nothing else:

- the compiled extensions (``pcdet.ops.*.*_cuda``, ``*_ext``) and ``pcdet/version.py``, which
  OpenPCDet's ``setup.py`` writes at build time;
- optional third-party packages that its package ``__init__``s import for other models and
  datasets (spconv, torchvision, kornia, av2, SharedArray, ...), only when not installed;
- TorchScript is off while the package is imported: ``argo2_utils/so3.py`` scripts a kornia
  function at import time, and kornia is one of the stand-ins;
- ``Tensor.cuda()`` is the identity inside :func:`cuda_calls_on_cpu`: OpenPCDet's anchor head
  and losses move their constant tensors (anchors, code weights) with ``.cuda()`` when built.

A stand-in is an empty module whose attributes are placeholder classes that raise when called,
naming the missing module; ``torchmetrics`` (imported by Open3DSOT's metrics) gets the two
names that file uses. The stubs' finder sits at the end of ``sys.meta_path``, so an installed
package is always used instead, and only while the reference code is imported: the stubs leave
``sys.modules`` right after (the reference modules keep their references), so other code in
the same test session (torch.utils.tensorboard probing tensorflow, say) never sees one.

``openpcdet`` (a module-scoped fixture) yields the imported ``pcdet`` package and removes it
again (and the stubs, and any registry change of ours) at teardown, so the hand-written
stand-in package of ``plugin_packages.py`` can be imported by other tests. Tests skip with a
reason when ../shared/reference is absent.
"""
import contextlib
import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
import types
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.jit._state

from plugin_packages import registry_restored

REPO_ROOT = Path(__file__).resolve().parent.parent
REFERENCE_ROOT = Path(os.environ.get('PCDET_SOT_REFERENCE', REPO_ROOT.parent / 'shared' / 'reference'))
OPENPCDET_ROOT = REFERENCE_ROOT / 'OpenPCDet'
OPEN3DSOT_METRICS = REFERENCE_ROOT / 'Open3DSOT' / 'utils' / 'metrics.py'
POINTPILLAR_CFG = OPENPCDET_ROOT / 'tools' / 'cfgs' / 'kitti_models' / 'pointpillar.yaml'
# our PillarVFE keys for OpenPCDet's arithmetic (pcdet_sot/models/vfe/pillar_vfe.py)
OPENPCDET_MODE = {'ACTIVATION': 'ReLU', 'MASK_PADDED_SLOTS': False}

# optional imports of OpenPCDet's and Open3DSOT's modules; stubbed only when not installed
OPTIONAL_IMPORTS = ('spconv', 'cumm', 'torchvision', 'kornia', 'av2', 'SharedArray', 'skimage', 'torch_scatter',
                    'pandas', 'pandaset', 'waymo_open_dataset', 'tensorflow', 'lyft_dataset_sdk', 'cv2',
                    'tensorboardX', 'torchmetrics', 'nuscenes', 'fire', 'PIL')


def require(path):
    if not path.exists():
        pytest.skip(f'reference code not found at {path} (../shared/reference; set PCDET_SOT_REFERENCE '
                    f'to the folder holding OpenPCDet/ and Open3DSOT/)')
    return path


def _is_compiled_pcdet_op(name):
    return name.startswith('pcdet.ops.') and name.rsplit('.', 1)[-1].endswith(('_cuda', '_ext'))


class StubModule(types.ModuleType):
    """A missing module: each attribute is a placeholder class that raises when instantiated."""

    def __getattr__(self, name):
        if name.startswith('__'):
            raise AttributeError(name)
        missing = self.__name__

        def refuse(*args, **kwargs):
            raise RuntimeError(f'{missing}.{name} is a test stub ({missing} is not available on this '
                               f'machine; tests/reference_pcdet.py)')
        placeholder = type(name, (), {'__init__': refuse, '__module__': missing})
        setattr(self, name, placeholder)
        return placeholder


def _torchmetrics_names(module):
    """The two names Open3DSOT's utils/metrics.py takes from torchmetrics, with its semantics:
    ``Metric`` keeps list states (``add_state``), ``dim_zero_cat`` concatenates them."""
    import torch

    class Metric(torch.nn.Module):
        def __init__(self, dist_sync_on_step=False, **kwargs):
            super().__init__()

        def add_state(self, name, default, **kwargs):
            setattr(self, name, list(default))

    def dim_zero_cat(x):
        return torch.cat([y.reshape(1) if y.ndim == 0 else y for y in x], dim=0)

    if module.__name__ == 'torchmetrics':
        module.Metric = Metric
    elif module.__name__ == 'torchmetrics.utilities.data':
        module.dim_zero_cat = dim_zero_cat


class StubFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def __init__(self):
        self.stubbed = []

    def find_spec(self, fullname, path, target=None):
        if fullname.split('.')[0] in OPTIONAL_IMPORTS or fullname == 'pcdet.version' or _is_compiled_pcdet_op(fullname):
            return importlib.machinery.ModuleSpec(fullname, self, is_package=True)
        return None

    def create_module(self, spec):
        self.stubbed.append(spec.name)
        return StubModule(spec.name)

    def exec_module(self, module):
        module.__path__ = []
        if module.__name__ == 'pcdet.version':
            module.__version__ = '0.0.0+reference'
        elif module.__name__ == 'spconv':
            module.__version__ = '0.0'  # spconv_utils.py parses it; below 2.2 it sets nothing
        elif module.__name__.startswith('torchmetrics'):
            _torchmetrics_names(module)


def _loaded_from(names):
    return [m for m in sys.modules if m.split('.')[0] in names]


@contextlib.contextmanager
def stubs_installed():
    finder = StubFinder()
    sys.meta_path.append(finder)
    try:
        yield finder
    finally:
        sys.meta_path.remove(finder)
        for name in finder.stubbed:
            sys.modules.pop(name, None)


@contextlib.contextmanager
def reference_openpcdet():
    """The real ``pcdet`` package of the reference tree (models and datasets imported)."""
    require(OPENPCDET_ROOT / 'pcdet')
    clash = _loaded_from({'pcdet'})
    if clash:
        raise RuntimeError(f'another pcdet package is already imported ({clash[0]}); the reference one cannot load')
    sys.path.insert(0, str(OPENPCDET_ROOT))
    was_enabled = bool(torch.jit._state._enabled)
    try:
        with registry_restored():
            with stubs_installed():  # the stubs leave sys.modules once pcdet holds them
                torch.jit._state.disable()
                try:
                    with warnings.catch_warnings():  # their files' invalid escapes, deprecated torch APIs
                        warnings.simplefilter('ignore')
                        pcdet = importlib.import_module('pcdet')
                        importlib.import_module('pcdet.models')
                        importlib.import_module('pcdet.datasets')
                finally:
                    if was_enabled:
                        torch.jit._state.enable()
            yield pcdet
    finally:
        sys.path.remove(str(OPENPCDET_ROOT))
        for name in _loaded_from({'pcdet'}):
            del sys.modules[name]
        importlib.invalidate_caches()


@pytest.fixture(scope='module')
def openpcdet():
    with reference_openpcdet() as pcdet:
        yield pcdet


@contextlib.contextmanager
def cuda_calls_on_cpu():
    """``tensor.cuda()`` returns the tensor itself (a CPU machine has no CUDA device)."""
    original = torch.Tensor.cuda
    torch.Tensor.cuda = lambda self, *args, **kwargs: self
    try:
        yield
    finally:
        torch.Tensor.cuda = original


def load_open3dsot_metrics():
    """Open3DSOT's ``utils/metrics.py`` as a module (stubs for what is not installed)."""
    path = require(OPEN3DSOT_METRICS)
    with stubs_installed():
        spec = importlib.util.spec_from_file_location('open3dsot_metrics', path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


def openpcdet_config(openpcdet_pkg, path=POINTPILLAR_CFG):
    """A config of the reference tree read by OpenPCDet's own ``cfg_from_yaml_file`` (its
    ``_BASE_CONFIG_`` paths are relative to ``tools/``, where OpenPCDet runs)."""
    from pcdet.config import cfg_from_yaml_file
    from easydict import EasyDict

    cwd = os.getcwd()
    os.chdir(OPENPCDET_ROOT / 'tools')
    try:
        return cfg_from_yaml_file(str(require(path)), EasyDict())
    finally:
        os.chdir(cwd)


def random_pillars(pc_range, voxel, grid, num_pillars=400, max_points=32, batch_size=2, seed=0):
    """OpenPCDet-style voxels: 1..max_points points inside each (distinct) pillar cell, padded slots zero."""
    rng = np.random.default_rng(seed)
    cells = rng.choice(grid[0] * grid[1], size=num_pillars, replace=False)
    ix, iy = cells % grid[0], cells // grid[0]
    counts = rng.integers(1, max_points + 1, size=num_pillars)
    counts[:5] = max_points  # some full pillars: no padded slot at all
    voxels = np.zeros((num_pillars, max_points, 4), dtype=np.float32)
    for i in range(num_pillars):
        n = counts[i]
        xyz = rng.uniform(0, 1, size=(n, 3)) * voxel + pc_range[:3] + np.array([ix[i], iy[i], 0]) * voxel
        voxels[i, :n, :3] = xyz
        voxels[i, :n, 3] = rng.uniform(0, 1, size=n)
    sample = np.sort(rng.integers(0, batch_size, size=num_pillars))
    sample[-1] = batch_size - 1
    coords = np.stack([sample, np.zeros_like(ix), iy, ix], axis=1).astype(np.int32)
    return {'voxels': torch.from_numpy(voxels), 'voxel_num_points': torch.from_numpy(counts.astype(np.int32)),
            'voxel_coords': torch.from_numpy(coords), 'batch_size': batch_size}


def randomize_norms(module, seed=1):
    generator = torch.Generator().manual_seed(seed)
    for norm in module.modules():
        if isinstance(norm, torch.nn.BatchNorm1d):
            with torch.no_grad():
                norm.weight.copy_(torch.rand(norm.num_features, generator=generator) + 0.5)
                norm.bias.copy_(torch.randn(norm.num_features, generator=generator))
                norm.running_mean.copy_(torch.randn(norm.num_features, generator=generator))
                norm.running_var.copy_(torch.rand(norm.num_features, generator=generator) + 0.5)
