"""Two CPU processes (gloo): sharded evaluation equals the single-process one."""
import json
import os
import socket

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.baselines import ConstantVelocityTracker
from pcdet_sot.utils import common_utils
from toy_world import ToyFrames, toy_tracklets


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _world():
    frames = ToyFrames(num_sequences=3, objects_per_sequence=3, num_frames=8, seed=5)  # 9 tracklets
    return frames, toy_tracklets(frames)


def _eval_worker(rank, world_size, port, out_dir):
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size),
                      MASTER_ADDR='127.0.0.1', MASTER_PORT=str(port))
    torch.set_num_threads(1)
    common_utils.init_dist_pytorch(backend='gloo')
    frames, tracklets = _world()
    local = evaluator.track_tracklets(ConstantVelocityTracker, frames, tracklets,
                                      common_utils.shard_indices(len(tracklets), rank, world_size), show_pbar=False)
    records, summary, _ = evaluator.evaluate(ConstantVelocityTracker, frames, tracklets, show_pbar=False)
    with open(os.path.join(out_dir, f'rank{rank}.json'), 'w') as f:
        json.dump({'local': local, 'records': records, 'summary': summary,
                   'dist_info': common_utils.get_dist_info()}, f)
    dist.destroy_process_group()


def test_two_process_evaluation_equals_single_process(tmp_path):
    frames, tracklets = _world()
    single_records, single_summary, _ = evaluator.evaluate(ConstantVelocityTracker, frames, tracklets,
                                                           show_pbar=False)
    mp.start_processes(_eval_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True,
                       start_method='spawn')
    outs = [json.loads((tmp_path / f'rank{r}.json').read_text()) for r in range(2)]
    assert [o['dist_info'] for o in outs] == [[0, 2], [1, 2]]
    # the shards were uneven (5 + 4 tracklets) and disjoint
    shard_tracklets = [{r['tracklet'] for r in o['local']} for o in outs]
    assert [len(s) for s in shard_tracklets] == [5, 4] and not shard_tracklets[0] & shard_tracklets[1]
    for out in outs:
        assert out['records'] == json.loads(json.dumps(single_records))
        assert out['summary'] == json.loads(json.dumps(single_summary))


def test_init_dist_pytorch_names_missing_variables(monkeypatch):
    for key in ('RANK', 'WORLD_SIZE', 'LOCAL_RANK', 'MASTER_ADDR', 'MASTER_PORT'):
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(RuntimeError, match='torchrun'):
        common_utils.init_dist_pytorch()
