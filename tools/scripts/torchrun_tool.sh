#!/usr/bin/env bash
# tools/scripts/torchrun_tool.sh TOOL NUM_PROCESSES [TOOL flags...]: run tools/TOOL.py under
# torchrun with --launcher pytorch on a free port (PORT overrides it). gloo on CPU, nccl on GPU
# (chosen in pcdet_sot.utils.common_utils.init_dist_pytorch).
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: $(dirname "$0")/dist_${1:-TOOL}.sh NUM_PROCESSES [tools/${1:-TOOL}.py flags]" >&2
  exit 2
fi
TOOL=$1
NPROC=$2
shift 2
TOOLS="$(cd "$(dirname "$0")/.." && pwd)"
PORT=${PORT:-$(python -c 'import socket; s=socket.socket(); s.bind(("", 0)); print(s.getsockname()[1]); s.close()')}
exec torchrun --nproc_per_node="$NPROC" --master_port="$PORT" "$TOOLS/$TOOL.py" --launcher pytorch "$@"
