#!/usr/bin/env bash
# Distributed evaluation: tools/scripts/dist_test.sh NUM_PROCESSES --cfg_file CFG --ckpt CKPT [test.py flags...]
# Tracklets are sharded across the processes; the numbers equal a single-process run.
set -euo pipefail
if [ $# -lt 1 ]; then
  echo "usage: $0 NUM_PROCESSES --cfg_file CFG (--ckpt CKPT | --eval_all) [tools/test.py flags]" >&2
  exit 2
fi
NPROC=$1
shift
TOOLS="$(cd "$(dirname "$0")/.." && pwd)"
PORT=${PORT:-$(python -c 'import socket; s=socket.socket(); s.bind(("", 0)); print(s.getsockname()[1]); s.close()')}
exec torchrun --nproc_per_node="$NPROC" --master_port="$PORT" "$TOOLS/test.py" --launcher pytorch "$@"
