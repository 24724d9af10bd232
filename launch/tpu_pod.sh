#!/usr/bin/env bash
# Train on a Cloud TPU VM slice (e.g. v5p-64): create it (or reuse it), copy this checkout to every
# worker, install the requirements with TPU JAX, and run the trainer on all workers at once.
# jax.distributed.initialize() finds the other workers by itself on a TPU slice.
#
#   TPU_NAME=sato-v5p ZONE=us-east5-a CKPT_DIR=gs://my-bucket/stage1 \
#     launch/tpu_pod.sh configs/stage1_tri.yaml [--set key=value ...]
#
# Variables (required): TPU_NAME, ZONE, CKPT_DIR (a gs:// path: every worker writes its checkpoint shards there).
# Optional: PROJECT (default: gcloud's), ACCELERATOR_TYPE (v5p-64), RUNTIME_VERSION (v2-alpha-tpuv5),
#   SPOT=1 (spot capacity; preempted jobs resume with the same command), REMOTE_DIR (~/sato_jax),
#   WORKDIR (logs on worker 0, default runs/<config name>), SKIP_INSTALL=1 (code copy only),
#   JAX_TPU_PACKAGE (default "jax[tpu]"),
#   DRY_RUN=1 (or --dry-run as the first argument): print the commands it would run, one per line,
#   shell-quoted, and run none (no cloud access; create is printed for when describe finds no TPU VM).
# Every run passes --resume: re-running the same command after a preemption continues the job.
set -euo pipefail

if [[ "${1:-}" == --dry-run ]]; then
  DRY_RUN=1
  shift
fi
DRY_RUN=${DRY_RUN:-}
[[ "$DRY_RUN" == 0 ]] && DRY_RUN=
# One word as a shell would need it: bare when safe, else single-quoted.
quote() {
  if [[ "$1" =~ ^[A-Za-z0-9_./:=@,+%-]+$ ]]; then printf '%s' "$1"; else printf '%s' "${1@Q}"; fi
}
# Run a command, or under DRY_RUN print it.
run() {
  if [[ -n "$DRY_RUN" ]]; then
    local out="" word
    for word in "$@"; do out+="${out:+ }$(quote "$word")"; done
    printf '%s\n' "$out"
  else
    "$@"
  fi
}

if [[ $# -lt 1 ]]; then
  echo "usage: TPU_NAME=... ZONE=... CKPT_DIR=gs://... $0 [--dry-run] CONFIG.yaml [train args...]" >&2
  exit 2
fi
CONFIG=$1
shift
: "${TPU_NAME:?set TPU_NAME (the TPU VM name)}"
: "${ZONE:?set ZONE (e.g. us-east5-a)}"
: "${CKPT_DIR:?set CKPT_DIR to a gs:// path all workers can write}"
if [[ -z "${PROJECT:-}" ]]; then
  PROJECT=$(gcloud config get-value project 2>/dev/null) || PROJECT=""
  [[ -n "$PROJECT" ]] || { echo "set PROJECT (gcloud has no default project)" >&2; exit 2; }
fi
ACCELERATOR_TYPE=${ACCELERATOR_TYPE:-v5p-64}
RUNTIME_VERSION=${RUNTIME_VERSION:-v2-alpha-tpuv5}
REMOTE_DIR=${REMOTE_DIR:-sato_jax}
JAX_TPU_PACKAGE=${JAX_TPU_PACKAGE:-jax[tpu]}
WORKDIR_ARG=()
if [[ -n "${WORKDIR:-}" ]]; then WORKDIR_ARG=(--workdir "$WORKDIR"); fi
TPU=(gcloud compute tpus tpu-vm --project "$PROJECT" --zone "$ZONE")

cd "$(dirname "$0")/.."

create=("${TPU[@]}" create "$TPU_NAME" --accelerator-type "$ACCELERATOR_TYPE" --version "$RUNTIME_VERSION"
  ${SPOT:+--spot})
if [[ -n "$DRY_RUN" ]]; then
  run "${TPU[@]}" describe "$TPU_NAME"
  echo "# if describe finds no TPU VM $TPU_NAME:"
  run "${create[@]}"
elif ! "${TPU[@]}" describe "$TPU_NAME" >/dev/null 2>&1; then
  echo "creating $ACCELERATOR_TYPE slice $TPU_NAME in $ZONE" >&2
  "${create[@]}"
else
  echo "reusing TPU VM $TPU_NAME" >&2
fi

# Copy the tracked files of this checkout (not runs/ or caches) to every worker.
if [[ -n "$DRY_RUN" ]]; then
  archive=${TMPDIR:-/tmp}/sato_jax.XXXXXX.tgz # mktemp's template: the real name fills in the X's
  echo "git ls-files -z | tar --null -czf $(quote "$archive") -T -"
else
  archive=$(mktemp -t sato_jax.XXXXXX.tgz)
  trap 'rm -f "$archive"' EXIT
  git ls-files -z | tar --null -czf "$archive" -T -
fi
run "${TPU[@]}" scp "$archive" "$TPU_NAME":sato_jax.tgz --worker=all
setup="mkdir -p $REMOTE_DIR && tar -xzf sato_jax.tgz -C $REMOTE_DIR"
if [[ -z "${SKIP_INSTALL:-}" ]]; then
  setup+=" && cd $REMOTE_DIR && python3 -m pip install -q -U -r requirements.txt '$JAX_TPU_PACKAGE'"
fi
run "${TPU[@]}" ssh "$TPU_NAME" --worker=all --command "$setup"

# Quote the train args for the remote shell.
train_args=$(printf ' %q' --config "$CONFIG" --distributed on --resume --no-progress \
  --set "checkpoint.dir=$CKPT_DIR" "${WORKDIR_ARG[@]}" "$@")
run "${TPU[@]}" ssh "$TPU_NAME" --worker=all --command "cd $REMOTE_DIR && python3 -m sato_jax.train$train_args"
