#!/usr/bin/env bash
# N training processes on this machine over loopback (CPU, gloo collectives): the same code path as a
# multi-host TPU/GPU job, for testing. Every process gets the same train args.
#
#   launch/local_multihost.sh N --config configs/tiny.yaml --workdir runs/mh [--set key=value ...]
#
# Variables: PORT (coordinator port on 127.0.0.1; default: a free one), LOG_DIR (per-process logs
# process_<i>.log; default: a new temp dir), DEVICES_PER_PROCESS (forced CPU devices each; default 1),
# PYTHON (default: python), GLIBC_TUNABLES (default glibc.malloc.hugetlb=1: huge pages for the
# per-step XLA:CPU buffers, ~7x fewer page faults).
# Exits non-zero if any process fails (the others are then stopped).
set -uo pipefail

if [[ $# -lt 1 || ! "$1" =~ ^[0-9]+$ || "$1" -lt 1 ]]; then
  echo "usage: $0 N [train args...]   (N = number of processes >= 1)" >&2
  exit 2
fi
N=$1
shift
PYTHON=${PYTHON:-python}
PORT=${PORT:-$("$PYTHON" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
LOG_DIR=${LOG_DIR:-$(mktemp -d -t sato_multihost.XXXXXX)}
DEVICES_PER_PROCESS=${DEVICES_PER_PROCESS:-1}
mkdir -p "$LOG_DIR"
cd "$(dirname "$0")/.."

pids=()
stop_all() {
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null; done
}
trap 'stop_all; exit 130' INT TERM

for ((i = 0; i < N; i++)); do
  JAX_PLATFORMS=cpu GLIBC_TUNABLES="${GLIBC_TUNABLES:-glibc.malloc.hugetlb=1}" \
    XLA_FLAGS="--xla_force_host_platform_device_count=${DEVICES_PER_PROCESS} ${XLA_FLAGS:-}" \
    SATO_COORDINATOR_ADDRESS="127.0.0.1:${PORT}" SATO_NUM_PROCESSES="$N" SATO_PROCESS_ID="$i" \
    "$PYTHON" -m sato_jax.train --distributed on --no-progress "$@" >"$LOG_DIR/process_$i.log" 2>&1 &
  pids+=($!)
done
echo "launched $N processes (coordinator 127.0.0.1:$PORT); logs in $LOG_DIR" >&2

status=0
declare -A running
for pid in "${pids[@]}"; do running[$pid]=1; done
while ((${#running[@]} > 0)); do
  for pid in "${!running[@]}"; do
    if ! kill -0 "$pid" 2>/dev/null; then
      wait "$pid"
      rc=$?
      unset "running[$pid]"
      if ((rc != 0 && status == 0)); then
        status=$rc
        echo "a process failed (exit $rc): stopping the others" >&2
        stop_all
      fi
    fi
  done
  sleep 0.5
done

for ((i = 0; i < N; i++)); do
  echo "=== process $i ($LOG_DIR/process_$i.log) ==="
  grep -v -E "^\[Gloo\]|Warning" "$LOG_DIR/process_$i.log" || true
done
exit "$status"
