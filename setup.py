import os

from setuptools import find_packages, setup


def read_version():
    ns = {}
    with open(os.path.join(os.path.dirname(__file__), 'pcdet_sot', 'version.py')) as f:
        exec(f.read(), ns)
    return ns['__version__']


setup(
    name='pcdet_sot',
    version=read_version(),
    description='OpenPCDet-style library for LiDAR 3D single-object tracking (PillarTrack, SMAT)',
    packages=find_packages(exclude=('tests', 'tools')),
    python_requires='>=3.9',
    install_requires=[
        # The CPU build is installed first by `pip install torch==2.13.0` (see README);
        # this range is satisfied by it and never pulls a CUDA wheel on top.
        'torch>=2.1',
        'numpy',
        'easydict',
        'pyyaml',
        'numba',
        'scipy',            # linear_sum_assignment (Hungarian matching of the set-prediction head)
        'scikit-learn',
        'tqdm',
        'matplotlib',       # tools/demo.py (the README's main command) saves bird's-eye-view PNGs
    ],
    extras_require={
        'dev': ['pytest', 'shapely', 'matplotlib', 'tensorboard'],
        'viz': ['matplotlib'],
        'tensorboard': ['tensorboard'],
        'nuscenes': ['nuscenes-devkit'],
        'onnx': ['onnx', 'onnxruntime'],
    },
    entry_points={'pcdet_sot.plugins': []},
    license='Apache-2.0',
)
