#!/usr/bin/env bash
# Distributed training: tools/scripts/dist_train.sh NUM_PROCESSES --cfg_file CFG [train.py flags...]
# gloo on CPU, nccl on GPU (chosen in pcdet_sot.utils.common_utils.init_dist_pytorch).
set -euo pipefail
if [ $# -lt 1 ]; then
  echo "usage: $0 NUM_PROCESSES --cfg_file CFG [tools/train.py flags]" >&2
  exit 2
fi
NPROC=$1
shift
TOOLS="$(cd "$(dirname "$0")/.." && pwd)"
PORT=${PORT:-$(python -c 'import socket; s=socket.socket(); s.bind(("", 0)); print(s.getsockname()[1]); s.close()')}
exec torchrun --nproc_per_node="$NPROC" --master_port="$PORT" "$TOOLS/train.py" --launcher pytorch "$@"
