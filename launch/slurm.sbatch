#!/usr/bin/env bash
# Multi-node GPU training under SLURM: one process per GPU (srun), jax.distributed over the job.
#
#   sbatch launch/slurm.sbatch configs/stage1_tri.yaml [--set key=value ...]
#   sbatch --nodes=32 launch/slurm.sbatch configs/stage2_uv.yaml --set train.grad_accum=1   # 256 GPUs
#
# Variables: VENV (a virtualenv with requirements.txt + jax[cuda12] installed; default .venv, used if it
#   exists, else the python of the submitting environment),
#   WORKDIR (default runs/<config name>; must be on a filesystem all nodes share, as are
#   its checkpoints), PORT (coordinator port on the first node, default 12355).
# SLURM sends SIGTERM 5 minutes before the time limit (--signal): the trainer saves a checkpoint
# and exits; resubmitting the same command continues (--resume is always passed).
#SBATCH --job-name=sato
#SBATCH --nodes=8
#SBATCH --ntasks-per-node=8
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=12
#SBATCH --time=72:00:00
#SBATCH --signal=TERM@300
#SBATCH --output=slurm-%x-%j.out
set -euo pipefail

if [[ $# -lt 1 ]]; then
  echo "usage: sbatch $0 CONFIG.yaml [train args...]" >&2
  exit 2
fi
CONFIG=$1
shift
cd "${SLURM_SUBMIT_DIR:-$(dirname "$0")/..}"
# A virtualenv if there is one; else the environment the job was submitted with (sbatch --export=ALL).
if [[ -n "${VENV:-}" && ! -f "$VENV/bin/activate" ]]; then
  echo "VENV=$VENV has no bin/activate" >&2
  exit 2
fi
VENV=${VENV:-.venv}
if [[ -f "$VENV/bin/activate" ]]; then
  # shellcheck disable=SC1091
  source "$VENV/bin/activate"
fi
WORKDIR_ARG=()
if [[ -n "${WORKDIR:-}" ]]; then WORKDIR_ARG=(--workdir "$WORKDIR"); fi

# sed reads the whole list (head would close the pipe early: SIGPIPE fails the job under pipefail).
COORDINATOR="$(scontrol show hostnames "$SLURM_JOB_NODELIST" | sed -n 1p):${PORT:-12355}"
export COORDINATOR
echo "coordinator $COORDINATOR, $SLURM_NTASKS processes on $SLURM_JOB_NUM_NODES nodes" >&2

# One task per GPU: each sees only its own GPU; process id = global task rank.
srun --kill-on-bad-exit=1 --label bash -c '
  export CUDA_VISIBLE_DEVICES=$SLURM_LOCALID
  exec python -m sato_jax.train --distributed on --resume --no-progress \
    --coordinator-address "$COORDINATOR" --num-processes "$SLURM_NTASKS" --process-id "$SLURM_PROCID" "$@"
' sato_train --config "$CONFIG" "${WORKDIR_ARG[@]}" "$@"
