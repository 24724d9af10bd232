#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for testing launch/slurm.sbatch for real: starts slurmctld and
# slurmd with a generated minimal slurm.conf in a temp dir, submits launch/slurm.sbatch for N tasks on
# this node (CPU, gloo collectives), waits for the job, prints the tail of its log, tears the daemons
# down (also on Ctrl-C / SIGTERM) and exits with the job's exit status.
#
#   launch/local_slurm.sh N --config configs/tiny.yaml --workdir runs/slurm [--set key=value ...]
#
# The train args are those of `python -m sato_jax.train` (--config is passed to slurm.sbatch as its
# CONFIG argument, the rest after it). The job gets this shell's environment (--export=ALL), so the
# current Python runs it; the cluster-sized #SBATCH directives of slurm.sbatch (nodes, GPUs, CPUs,
# time, output) are overridden on the sbatch command line, nothing in slurm.sbatch changes.
# If sbatch / slurmctld / slurmd are missing it installs Debian's slurm-wlm with apt (root only).
#
# Variables: LOG_DIR (job log slurm-<id>.out and daemon logs; default: a new temp dir, kept),
#   AUTH (auto | none | munge; auto = auth/none when this Slurm has the plugin (Debian 12's 22.05 has),
#   else munge with a generated key and a munged of its own in the temp dir), TIME_LIMIT (the job's
#   --time in whole minutes, at least 7, default 20: slurm.sbatch's SIGTERM comes 5 minutes before it),
#   WAIT_TIMEOUT (seconds to wait for the job, default TIME_LIMIT*60+60), LOG_TAIL (job log lines printed,
#   default 200), PORT (jax.distributed coordinator port; default: a free one), JAX_PLATFORMS (default
#   cpu), PYTHON (for picking free ports; default python).
# Exit status: the job's (its exit code, 128+signal, or 1 if it failed without one), 2 bad usage,
#   124 the job did not finish within WAIT_TIMEOUT, 75 no SLURM cluster could be brought up here
#   (Slurm missing and not installable, or a daemon did not start).
set -uo pipefail

usage() {
  echo "usage: $0 N --config CONFIG.yaml [train args...]   (N = number of tasks >= 1)" >&2
  exit 2
}
if [[ $# -lt 1 || ! "$1" =~ ^[0-9]+$ || "$1" -lt 1 ]]; then usage; fi
N=$1
shift
CONFIG=""
TRAIN_ARGS=()
while (($# > 0)); do
  case $1 in
    --config) [[ $# -ge 2 ]] || usage; CONFIG=$2; shift 2 ;;
    --config=*) CONFIG=${1#--config=}; shift ;;
    *) TRAIN_ARGS+=("$1"); shift ;;
  esac
done
[[ -n "$CONFIG" ]] || usage

cd "$(dirname "$0")/.." || exit 2
ROOT=$(pwd)
PYTHON=${PYTHON:-python}
LOG_DIR=${LOG_DIR:-$(mktemp -d -t sato_slurm_logs.XXXXXX)}
mkdir -p "$LOG_DIR"
LOG_DIR=$(cd "$LOG_DIR" && pwd)
TIME_LIMIT=${TIME_LIMIT:-20}
# slurm.sbatch asks for SIGTERM 5 minutes before the limit (--signal=TERM@300): a shorter limit would stop
# the trainer (checkpoint, exit 0) as soon as it starts.
if [[ ! "$TIME_LIMIT" =~ ^[0-9]+$ ]] || ((TIME_LIMIT < 7)); then
  echo "TIME_LIMIT=$TIME_LIMIT: give whole minutes >= 7 (slurm.sbatch's SIGTERM comes 5 minutes before the limit)" >&2
  exit 2
fi
WAIT_TIMEOUT=${WAIT_TIMEOUT:-$((TIME_LIMIT * 60 + 60))}
LOG_TAIL=${LOG_TAIL:-200}
AUTH=${AUTH:-auto}

say() { echo "local_slurm: $*" >&2; }
unavailable() {
  say "unavailable: $*"
  exit 75
}

# ----------------------------------------------------------------------------- Slurm binaries
install_slurm() {
  if [[ $(id -u) -ne 0 ]]; then
    unavailable "sbatch/slurmctld/slurmd not found and not root (cannot apt-get install)"
  fi
  command -v apt-get >/dev/null || unavailable "sbatch/slurmctld/slurmd not found and no apt-get"
  say "installing slurm-wlm and munge with apt-get"
  # Package scripts must not start the system's slurm/munge services (they would use /etc/slurm).
  local policy=/usr/sbin/policy-rc.d made_policy=0
  if [[ ! -e $policy ]]; then
    printf '#!/bin/sh\nexit 101\n' >"$policy" && chmod +x "$policy" && made_policy=1
    trap 'rm -f /usr/sbin/policy-rc.d' EXIT # also if apt-get is interrupted
  fi
  local ok=1
  DEBIAN_FRONTEND=noninteractive timeout 300 apt-get update -q >"$LOG_DIR/apt.log" 2>&1 || ok=0
  if ((ok)); then
    DEBIAN_FRONTEND=noninteractive timeout 600 apt-get install -y -q --no-install-recommends \
      -o Dpkg::Options::=--force-confdef -o Dpkg::Options::=--force-confold \
      slurm-wlm munge >>"$LOG_DIR/apt.log" 2>&1 || ok=0
  fi
  if ((made_policy)); then
    rm -f "$policy"
    trap - EXIT
  fi
  if ((!ok)); then
    tail -n 20 "$LOG_DIR/apt.log" >&2
    unavailable "apt-get install slurm-wlm munge failed (log: $LOG_DIR/apt.log)"
  fi
}
PATH=$PATH:/usr/sbin:/sbin
if ! command -v sbatch >/dev/null || ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null; then
  install_slurm
fi

NODE=$(hostname -s)
getent hosts "$NODE" >/dev/null || unavailable "this host's name $NODE does not resolve (slurm.sbatch uses it as the coordinator)"
if [[ $AUTH == auto ]]; then
  AUTH=munge
  if compgen -G "/usr/lib/*/slurm*/auth_none.so" >/dev/null || compgen -G "/usr/lib*/slurm*/auth_none.so" >/dev/null; then
    AUTH=none
  fi
fi
[[ $AUTH == none || $AUTH == munge ]] || usage

# ----------------------------------------------------------------------------- teardown
STATE=$(mktemp -d -t sato_slurm.XXXXXX)
# Marks every process this script starts (daemons, job steps, tasks): teardown ends exactly those.
export SATO_LOCAL_SLURM=$STATE
daemon_pids=()
JOB_ID=""
JOB_DONE=0

teardown() {
  trap '' INT TERM
  if [[ -n $JOB_ID ]] && ((!JOB_DONE)); then
    say "cancelling job $JOB_ID"
    timeout 10 scancel "$JOB_ID" 2>/dev/null
    for _ in $(seq 20); do
      state=$(timeout 5 squeue -h -j "$JOB_ID" -o %T 2>/dev/null)
      [[ -z $state ]] && break
      sleep 0.5
    done
  fi
  for pid in "${daemon_pids[@]}"; do kill -TERM "$pid" 2>/dev/null; done
  for _ in $(seq 20); do
    alive=0
    for pid in "${daemon_pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
    ((alive)) || break
    sleep 0.5
  done
  for pid in "${daemon_pids[@]}"; do kill -KILL "$pid" 2>/dev/null; done
  # Anything left that this script started (a slurmstepd or task outliving its daemon): the tasks carry
  # the marker in their environment; a slurmstepd overwrites its environment with its title, but keeps
  # this run's slurmd log open.
  for proc in /proc/[0-9]*; do
    pid=${proc#/proc/}
    [[ $pid == "$$" || $pid == "$BASHPID" ]] && continue
    if { tr '\0' '\n' <"$proc/environ"; } 2>/dev/null | grep -qxF "SATO_LOCAL_SLURM=$STATE" ||
      { find "$proc/fd" -maxdepth 1 -lname "$LOG_DIR/slurm*.log" -print -quit | grep -q .; } 2>/dev/null; then
      say "killing leftover process $pid ($(tr '\0' ' ' <"$proc/cmdline" 2>/dev/null | cut -c1-60))"
      kill -KILL "$pid" 2>/dev/null
    fi
  done
  wait 2>/dev/null
  rm -rf "$STATE"
}
trap teardown EXIT
trap 'say "interrupted"; exit 130' INT
trap 'say "terminated"; exit 143' TERM

# ----------------------------------------------------------------------------- cluster
read -r CTLD_PORT SLURMD_PORT FREE_PORT < <("$PYTHON" -c '
import socket
socks = [socket.socket() for _ in range(3)]
for s in socks:
    s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in socks))')
[[ -n ${FREE_PORT:-} ]] || unavailable "could not pick free ports with $PYTHON"
export PORT=${PORT:-$FREE_PORT}
CPUS=$(nproc)
((N > CPUS)) && CPUS=$N # more tasks than cores: declared CPUs (config_overrides) oversubscribe the node
MEM_MB=$(awk '/^MemTotal:/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
USER_NAME=$(id -un)
mkdir -p "$STATE/state" "$STATE/spool"

AUTH_CONF="AuthType=auth/none
CredType=cred/none"
if [[ $AUTH == munge ]]; then
  if ! command -v munged >/dev/null || ! command -v mungekey >/dev/null; then
    unavailable "AUTH=munge but munged/mungekey not found"
  fi
  mkdir -p "$STATE/munge" && chmod 700 "$STATE/munge"
  mungekey --create --keyfile="$STATE/munge/munge.key" >"$LOG_DIR/mungekey.log" 2>&1 || unavailable "mungekey failed"
  setsid munged --foreground --force --socket="$STATE/munge/munge.socket" --key-file="$STATE/munge/munge.key" \
    --log-file="$LOG_DIR/munged.log" --pid-file="$STATE/munge/munged.pid" \
    --seed-file="$STATE/munge/munged.seed" >>"$LOG_DIR/munged.log" 2>&1 </dev/null &
  daemon_pids+=($!)
  for _ in $(seq 50); do [[ -S $STATE/munge/munge.socket ]] && break; sleep 0.2; done
  [[ -S $STATE/munge/munge.socket ]] || { tail -n 20 "$LOG_DIR/munged.log" >&2; unavailable "munged did not start"; }
  AUTH_CONF="AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$STATE/munge/munge.socket"
fi

export SLURM_CONF=$STATE/slurm.conf
cat >"$SLURM_CONF" <<EOF
# Generated by launch/local_slurm.sh: one node ($NODE), removed at exit.
ClusterName=satolocal
SlurmctldHost=$NODE(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=$USER_NAME
SlurmdUser=$USER_NAME
$AUTH_CONF
StateSaveLocation=$STATE/state
SlurmdSpoolDir=$STATE/spool
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$LOG_DIR/slurmctld.log
SlurmdLogFile=$LOG_DIR/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/builtin
MpiDefault=none
MailProg=/bin/true
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
ReturnToService=2
SlurmdParameters=config_overrides
KillWait=5
MinJobAge=600
NodeName=$NODE NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=local Nodes=$NODE Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:4
EOF

# Own sessions: a Ctrl-C in the terminal reaches this script only, whose teardown cancels the job while
# the daemons still run, then stops them.
setsid slurmctld -D >"$LOG_DIR/slurmctld.out" 2>&1 </dev/null &
daemon_pids+=($!)
setsid slurmd -D -N "$NODE" >"$LOG_DIR/slurmd.out" 2>&1 </dev/null &
daemon_pids+=($!)
say "slurmctld + slurmd on $NODE (auth/$AUTH, $CPUS CPUs, ports $CTLD_PORT/$SLURMD_PORT, daemon pids ${daemon_pids[*]}); logs in $LOG_DIR"

node_state=""
for _ in $(seq 60); do
  for pid in "${daemon_pids[@]}"; do
    if ! kill -0 "$pid" 2>/dev/null; then
      tail -n 20 "$LOG_DIR"/slurm*.out >&2
      unavailable "a Slurm daemon exited at start-up (logs in $LOG_DIR)"
    fi
  done
  node_state=$(timeout 5 sinfo -h -n "$NODE" -o %T 2>/dev/null)
  [[ $node_state == idle ]] && break
  sleep 0.5
done
if [[ $node_state != idle ]]; then
  tail -n 20 "$LOG_DIR"/slurm*.out >&2
  unavailable "node $NODE not idle after 30 s (state: ${node_state:-no answer})"
fi

# ----------------------------------------------------------------------------- the job
export JAX_PLATFORMS=${JAX_PLATFORMS:-cpu}
submit=(sbatch --parsable --export=ALL --chdir="$ROOT" --job-name=sato-local
  --nodes=1 --ntasks="$N" --ntasks-per-node="$N" --gpus-per-node=0 --cpus-per-task=1
  --time="$TIME_LIMIT" --output="$LOG_DIR/slurm-%j.out"
  launch/slurm.sbatch "$CONFIG" "${TRAIN_ARGS[@]}")
say "${submit[*]}"
JOB_ID=$(timeout 30 "${submit[@]}") || unavailable "sbatch failed"
JOB_ID=${JOB_ID%%;*}
JOB_LOG=$LOG_DIR/slurm-$JOB_ID.out
say "job $JOB_ID submitted (log: $JOB_LOG)"

deadline=$((SECONDS + WAIT_TIMEOUT))
job_state="" exit_code=""
while :; do
  info=$(timeout 10 scontrol show job -o "$JOB_ID" 2>/dev/null)
  job_state=$(sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' <<<"$info")
  exit_code=$(sed -n 's/.* ExitCode=\([0-9]*:[0-9]*\).*/\1/p' <<<"$info")
  case $job_state in
    COMPLETED | FAILED | CANCELLED | TIMEOUT | NODE_FAIL | PREEMPTED | OUT_OF_MEMORY | BOOT_FAIL | DEADLINE)
      JOB_DONE=1
      break ;;
  esac
  if ((SECONDS >= deadline)); then
    say "job $JOB_ID still ${job_state:-unknown} after ${WAIT_TIMEOUT}s: cancelling it"
    break
  fi
  sleep 1
done

echo "=== job $JOB_ID: ${job_state:-unknown}, exit code ${exit_code:-?} ($JOB_LOG, last $LOG_TAIL lines) ==="
if [[ -f $JOB_LOG ]]; then
  grep -v -E '\[Gloo\]' "$JOB_LOG" | tail -n "$LOG_TAIL"
fi
if ((!JOB_DONE)); then exit 124; fi
code=${exit_code%%:*}
sig=${exit_code##*:}
if [[ $job_state == COMPLETED ]]; then exit 0; fi
if [[ -n $code && $code -ne 0 ]]; then exit "$code"; fi
if [[ -n $sig && $sig -ne 0 ]]; then exit $((128 + sig)); fi
exit 1
