"""``launch/local_slurm.sh 2``: launch/slurm.sbatch on a real one-node SLURM cluster brought up on localhost.

Runs under CI (root, apt): local_slurm.sh installs slurm-wlm when sbatch is missing. Outside CI the
test is skipped, with the reason, when Slurm is neither installed nor installable or its daemons do
not start here; under ``CI=true`` that is a failure.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time

import pytest
from example_ids_check import check_example_ids
from train_helpers import SMALL_MODEL

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
UNAVAILABLE = 75  # local_slurm.sh: no SLURM cluster could be brought up here
SMALL = [
    "train.steps=2", "train.log_every=1", "train.eval_every=0", "data.window=128", "data.num_points=256",
    "data.procedural.num_meshes=16", "data.eval_fraction=0.25", "train.batch_size=4",
    "train.record_example_ids=true",
    *SMALL_MODEL,  # the smallest real model: the launch is under test
]  # fmt: skip


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def _unavailable(reason: str):
    if _in_ci():
        pytest.fail(f"SLURM is unavailable under CI=true: {reason}")
    pytest.skip(f"SLURM unavailable: {reason}")


def _run(cmd, env, timeout):
    """Run cmd in its own process group; on timeout SIGTERM the group (local_slurm.sh tears down), then KILL."""
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
        pytest.fail(f"local_slurm.sh did not finish in {timeout} s:\n{out[-3000:]}\n{err[-3000:]}")
    return proc.returncode, out, err


@pytest.mark.slow
def test_slurm_sbatch_runs_two_tasks_on_a_local_cluster(tmp_path):
    path = f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin"
    installed = all(shutil.which(b, path=path) for b in ("sbatch", "slurmctld", "slurmd"))
    if not installed and (os.geteuid() != 0 or shutil.which("apt-get") is None):
        _unavailable("sbatch/slurmctld/slurmd are not installed and apt-get as root is not available")
    env = {
        **os.environ,
        "LOG_DIR": str(tmp_path / "logs"),
        # Minutes: slurm.sbatch's SIGTERM comes 5 minutes before the limit, SLURM ends a stuck job at 10 and
        # local_slurm.sh waits at most 11.
        "TIME_LIMIT": "10",
        "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]),
    }
    workdir = tmp_path / "run"
    cmd = ["bash", os.path.join(ROOT, "launch", "local_slurm.sh"), "2", "--config", "configs/tiny.yaml",
           "--workdir", str(workdir), "--no-tensorboard"]  # fmt: skip
    for item in SMALL:
        cmd += ["--set", item]
    t0 = time.perf_counter()
    rc, out, err = _run(cmd, env, timeout=1800)  # apt-get (at most 15 min) + the job (at most 11)
    print(f"local_slurm.sh 2: exit {rc} in {time.perf_counter() - t0:.0f} s")
    if rc == UNAVAILABLE:
        _unavailable(err.strip().splitlines()[-1] if err.strip() else "local_slurm.sh exit 75")
    assert rc == 0, out[-4000:] + err[-4000:]
    assert (workdir / "metrics.jsonl").is_file()
    assert "process 0 of 2" in out and "process 1 of 2" in out, out[-4000:]
    assert out.count("done: step 2/2") == 2, out[-4000:]  # both tasks trained to the end (no early SIGTERM)
    # Two tasks, two different shards (2 steps of the 3-step epoch: disjoint, each inside its own).
    fed = check_example_ids(workdir, "configs/tiny.yaml", SMALL, process_count=2, steps=2)
    assert [len(f) for f in fed["fed"]] == [4, 4]
    # The daemons are gone: local_slurm.sh tears them down before it exits.
    pids = re.search(r"daemon pids ([0-9 ]+)\)", err)
    assert pids, err[-3000:]
    assert not [pid for pid in map(int, pids.group(1).split()) if _alive(pid)], err[-3000:]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as status:
            return not any(line.startswith("State:") and "Z" in line for line in status)  # a zombie is gone
    except OSError:
        return False
