"""Thread defaults (pcdet_sot/utils/threads.py): the OpenMP wait policy is set before torch loads."""
import os
import subprocess
import sys

import pytest

from pcdet_sot.config import ROOT_DIR

PROBE = ("import os, sys\n{first}\nimport pcdet_sot\nfrom pcdet_sot.utils.threads import set_default_wait_policy\n"
         "policy = os.environ.get('OMP_WAIT_POLICY')\nimport torch\nprint(policy, set_default_wait_policy())")


def probe(first='', **env):
    base = {k: v for k, v in os.environ.items() if k != 'OMP_WAIT_POLICY'}
    base['PYTHONPATH'] = str(ROOT_DIR)   # this checkout's pcdet_sot, not an installed one
    done = subprocess.run([sys.executable, '-c', PROBE.format(first=first)], env=dict(base, **env),
                          capture_output=True, text=True, check=True)
    return done.stdout.split()


def test_import_sets_passive_before_torch_loads():
    assert probe() == ['PASSIVE', 'None']   # set on import; once torch is loaded the call changes nothing


def test_a_user_policy_is_kept():
    assert probe(OMP_WAIT_POLICY='ACTIVE') == ['ACTIVE', 'None']


@pytest.mark.parametrize('first', ['import torch'])
def test_torch_loaded_first_is_left_alone(first):
    assert probe(first) == ['None', 'None']


@pytest.mark.parametrize('cores, workers', [(1, 0), (2, 1), (3, 1), (4, 2), (5, 3), (6, 4), (64, 4)])
def test_default_workers_leave_two_cores_to_the_network_but_keep_one(monkeypatch, cores, workers):
    from pcdet_sot.utils import threads

    monkeypatch.setattr(threads, 'available_cores', lambda: cores)
    assert threads.default_workers() == workers
