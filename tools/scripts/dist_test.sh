#!/usr/bin/env bash
# Distributed evaluation: tools/scripts/dist_test.sh NUM_PROCESSES --cfg_file CFG (--ckpt CKPT | --eval_all) [test.py flags...]
# Tracklets are sharded across the processes; the numbers equal a single-process run.
exec "$(dirname "$0")/torchrun_tool.sh" test "$@"
