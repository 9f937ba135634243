"""The machine and the software a result was made with: the CPU's model name and instruction-set
flags, and the versions of the packages a number depends on. tools/test.py and tools/demo.py keep
:func:`environment` in their results; the benchmarks (tools/bench/) print the model, :func:`isa_summary`
and the environment in every section.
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
    """Which of the ``wanted`` instruction-set flags the CPU reports (Linux /proc/cpuinfo); None
    where there is no /proc/cpuinfo to read (not Linux), so that no caller reports them absent."""
    try:
        with open('/proc/cpuinfo') as f:
            flags = next((set(line.split(':', 1)[1].split()) for line in f if line.startswith('flags')), set())
    except OSError:
        return None
    return [w for w in wanted if w in flags]


# (name in a speed table, /proc/cpuinfo flag): what decides the fp32 / bf16 kernels a timing ran on
ISA_FLAGS = (('AVX2', 'avx2'), ('AVX-512', 'avx512f'), ('AVX512-BF16', 'avx512_bf16'), ('AMX', 'amx_tile'))


def isa_summary():
    """``AVX2 yes, AVX-512 no, AVX512-BF16 no, AMX no``: the instruction sets of :data:`ISA_FLAGS`
    this CPU has, for the Machine line of every benchmark section (tools/bench/bench_report.py)."""
    have = cpu_flags(tuple(flag for _, flag in ISA_FLAGS))
    if have is None:
        return 'instruction sets unknown (no /proc/cpuinfo)'
    return ', '.join(f"{name} {'yes' if flag in have else 'no'}" for name, flag in ISA_FLAGS)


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
