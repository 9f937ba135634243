"""pcdet_sot.utils.heap: freed memory kept in malloc's heap (by every CPU runner)."""
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
GLIBC = platform.system() == 'Linux' and platform.libc_ver()[0] == 'glibc'

# RSS growth (MiB) after a 256 MiB array is written and freed; the keep flag picks the setting
PROBE = """
import sys
import numpy as np
from pcdet_sot.utils.heap import keep_freed_memory, freed_memory_kept

def rss_mib():
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * 4096 / 2 ** 20

kept = keep_freed_memory() if sys.argv[1] == 'keep' else False
assert freed_memory_kept() == kept
before = rss_mib()
block = np.ones(256 * 2 ** 20 // 8)
del block
print(kept, rss_mib() - before)
"""


def _probe(mode):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, '-c', PROBE, mode], capture_output=True, text=True, env=env, check=True)
    kept, growth = out.stdout.split()
    return kept == 'True', float(growth)


@pytest.mark.skipif(not GLIBC, reason='keep_freed_memory applies to glibc malloc only')
def test_freed_memory_stays_in_the_process_only_when_kept():
    kept, growth = _probe('keep')
    assert kept and growth > 200      # the block came from the heap and stayed there for the next call
    default, growth = _probe('default')
    assert not default and growth < 50   # malloc's default: a fresh mapping, given back when freed


def test_a_cpu_runner_keeps_freed_memory_even_on_the_reference_path():
    code = ("import torch\n"
            "from pcdet_sot.inference.runner import FastPathOptions, TorchRunner\n"
            "from pcdet_sot.utils.heap import freed_memory_kept\n"
            "model = torch.nn.Linear(2, 2)\n"
            "print(freed_memory_kept())\n"
            "TorchRunner(model, FastPathOptions.reference()); print(freed_memory_kept())\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ['False', str(GLIBC)]


# minor page faults of a thread started after keep_freed_memory, per round of writing and
# freeing three 40 MiB blocks (together more than one 64 MiB heap of a thread's own arena)
THREAD_PROBE = """
import resource, threading
import numpy as np
from pcdet_sot.utils.heap import keep_freed_memory
keep_freed_memory()
faults = []
def work():
    for _ in range(3):
        start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        blocks = [np.ones(40 * 2 ** 20 // 8) for _ in range(3)]
        del blocks
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start)
thread = threading.Thread(target=work)
thread.start()
thread.join()
print(*faults)
"""


@pytest.mark.skipif(not GLIBC, reason='keep_freed_memory applies to glibc malloc only')
def test_threads_started_later_reuse_the_kept_memory():
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, '-c', THREAD_PROBE], capture_output=True, text=True, env=env, check=True)
    first, *later = (int(n) for n in out.stdout.split())
    assert first > 100        # the first round did fault its pages in
    assert max(later) < 50    # the later rounds reused them (a thread arena unmaps its emptied heaps: 500+)
