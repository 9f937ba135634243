#!/usr/bin/env bash
# Distributed training: tools/scripts/dist_train.sh NUM_PROCESSES --cfg_file CFG [train.py flags...]
exec "$(dirname "$0")/torchrun_tool.sh" train "$@"
