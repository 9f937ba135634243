"""The machine and the software a result was made with: the CPU's model name and instruction-set
flags, and the versions of the packages a number depends on. tools/test.py and tools/demo.py keep
:func:`environment` in their results; the benchmarks (tools/bench/) print all three in every section.
"""
import importlib.metadata
import platform
import subprocess


def cpu_model():
    """The CPU model name (``lscpu``'s "Model name", else /proc/cpuinfo, else the platform's)."""
    try:
        out = subprocess.run(['lscpu'], capture_output=True, text=True, check=True).stdout
        names = [line.split(':', 1)[1].strip() for line in out.splitlines() if line.startswith('Model name:')]
        if names:
            return names[0]
    except (OSError, subprocess.CalledProcessError):
        pass
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags(wanted=('avx2', 'avx512f', 'avx512_bf16', 'amx_bf16', 'amx_tile')):
    """Which of the ``wanted`` instruction-set flags the CPU reports (Linux /proc/cpuinfo)."""
    try:
        with open('/proc/cpuinfo') as f:
            flags = next((set(line.split(':', 1)[1].split()) for line in f if line.startswith('flags')), set())
    except OSError:
        return []
    return [w for w in wanted if w in flags]


def environment(packages=('numpy', 'torch', 'numba', 'onnxruntime')):
    """``Python 3.x, numpy a.b, torch c.d, ...``: the versions a published number depends on
    (packages that are not installed are left out)."""
    parts = [f'Python {platform.python_version()}']
    for name in packages:
        try:
            parts.append(f'{name} {importlib.metadata.version(name)}')
        except importlib.metadata.PackageNotFoundError:
            continue
    return ', '.join(parts)
