"""launch/tpu_pod.sh and launch/slurm.sbatch, run against fake gcloud / scontrol / srun on PATH.

The fakes log their arguments; the tests check the commands a real cluster would receive.
"""

from __future__ import annotations

import os
import stat
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _fake(bin_dir, name, body):
    path = bin_dir / name
    path.write_text("#!/usr/bin/env bash\n" + body)
    path.chmod(path.stat().st_mode | stat.S_IEXEC)


def _env(tmp_path, **extra):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    return bin_dir, {
        **os.environ,
        "PATH": f"{bin_dir}:{os.environ['PATH']}",
        "CALLS": str(tmp_path / "calls"),
        **extra,
    }


def _calls(tmp_path):
    return (tmp_path / "calls").read_text().splitlines()


def test_tpu_pod_creates_a_missing_slice_copies_code_and_runs_on_all_workers(tmp_path):
    bin_dir, env = _env(
        tmp_path, TPU_NAME="sato-v5p", ZONE="us-east5-a", PROJECT="proj", CKPT_DIR="gs://b/run", SPOT="1"
    )
    # describe fails (no such TPU yet); everything else succeeds.
    _fake(bin_dir, "gcloud", 'echo "gcloud $*" >> "$CALLS"; [[ " $* " != *" describe "* ]]\n')
    proc = subprocess.run(
        [os.path.join(ROOT, "launch", "tpu_pod.sh"), "configs/stage1_tri.yaml", "--set", "train.steps=5"],
        cwd=ROOT, env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    calls = _calls(tmp_path)
    create = next(c for c in calls if " create " in c)
    assert "sato-v5p" in create and "--accelerator-type v5p-64" in create and "--spot" in create
    assert any(" scp " in c and "--worker=all" in c for c in calls)
    run = [c for c in calls if " ssh " in c][-1]
    assert "--worker=all" in run
    assert "--command cd sato_jax && python3 -m sato_jax.train" in run
    assert any("pip install" in c and "requirements.txt" in c for c in calls)
    for piece in (
        "--config configs/stage1_tri.yaml",
        "--distributed on",
        "--resume",
        "checkpoint.dir=gs://b/run",
        "train.steps=5",
    ):
        assert piece in run, (piece, run)


def test_tpu_pod_reuses_an_existing_slice_and_requires_its_variables(tmp_path):
    bin_dir, env = _env(tmp_path, TPU_NAME="t", ZONE="z", PROJECT="p", CKPT_DIR="gs://b", SKIP_INSTALL="1")
    _fake(bin_dir, "gcloud", 'echo "gcloud $*" >> "$CALLS"\n')
    proc = subprocess.run(
        [os.path.join(ROOT, "launch", "tpu_pod.sh"), "configs/tiny.yaml"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert not any(" create " in c for c in _calls(tmp_path)) and "reusing" in proc.stderr
    assert not any("pip install" in c for c in _calls(tmp_path))
    missing = {k: v for k, v in env.items() if k != "CKPT_DIR"}
    proc = subprocess.run(
        [os.path.join(ROOT, "launch", "tpu_pod.sh"), "configs/tiny.yaml"],
        cwd=ROOT,
        env=missing,
        capture_output=True,
        text=True,
    )
    assert proc.returncode != 0 and "CKPT_DIR" in proc.stderr


def test_slurm_runs_one_process_per_gpu_with_the_first_node_as_coordinator(tmp_path):
    venv = tmp_path / "venv" / "bin"
    venv.mkdir(parents=True)
    (venv / "activate").write_text("")
    bin_dir, env = _env(
        tmp_path, VENV=str(tmp_path / "venv"), SLURM_JOB_NODELIST="gpu[01-08]", SLURM_NTASKS="64",
        SLURM_JOB_NUM_NODES="8", SLURM_SUBMIT_DIR=ROOT, PORT="4242",
    )  # fmt: skip
    _fake(bin_dir, "scontrol", 'printf "gpu01\\ngpu02\\n"\n')
    # srun: run the task command as task 9 (node 2, local GPU 1) with `python` faked too.
    _fake(bin_dir, "srun", 'echo "srun $*" >> "$CALLS"; shift 2; SLURM_LOCALID=1 SLURM_PROCID=9 "$@"\n')
    _fake(bin_dir, "python", 'echo "python $* CUDA_VISIBLE_DEVICES=$CUDA_VISIBLE_DEVICES" >> "$CALLS"\n')
    proc = subprocess.run(
        ["bash", os.path.join(ROOT, "launch", "slurm.sbatch"), "configs/stage1_tri.yaml", "--set", "train.steps=5"],
        cwd=ROOT, env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    calls = _calls(tmp_path)
    srun = next(c for c in calls if c.startswith("srun "))
    python = next(c for c in calls if c.startswith("python "))
    assert "--kill-on-bad-exit=1" in srun
    for piece in (
        "-m sato_jax.train --distributed on --resume",
        "--coordinator-address gpu01:4242",
        "--num-processes 64",
        "--process-id 9",
        "--config configs/stage1_tri.yaml --set train.steps=5",
        "CUDA_VISIBLE_DEVICES=1",
    ):
        assert piece in python, (piece, python)


def test_sbatch_header_asks_for_eight_gpus_per_node_and_a_sigterm_before_the_limit():
    header = open(os.path.join(ROOT, "launch", "slurm.sbatch")).read()
    assert "#SBATCH --gpus-per-node=8" in header and "#SBATCH --ntasks-per-node=8" in header
    assert "#SBATCH --signal=TERM@" in header


def test_tpu_pod_dry_run_prints_the_exact_commands_and_runs_none(tmp_path):
    # gcloud on PATH fails loudly: a dry run must not call it (nor need cloud access).
    bin_dir, env = _env(
        tmp_path, TPU_NAME="sato-v5p", ZONE="us-east5-a", PROJECT="proj", CKPT_DIR="gs://b/run",
        ACCELERATOR_TYPE="v5p-128", SPOT="1", TMPDIR="/tmp",
    )  # fmt: skip
    _fake(bin_dir, "gcloud", 'echo "gcloud $*" >> "$CALLS"; exit 1\n')
    tpu = "gcloud compute tpus tpu-vm --project proj --zone us-east5-a"
    expected = [
        f"{tpu} describe sato-v5p",
        "# if describe finds no TPU VM sato-v5p:",
        f"{tpu} create sato-v5p --accelerator-type v5p-128 --version v2-alpha-tpuv5 --spot",
        "git ls-files -z | tar --null -czf /tmp/sato_jax.XXXXXX.tgz -T -",
        f"{tpu} scp /tmp/sato_jax.XXXXXX.tgz sato-v5p:sato_jax.tgz --worker=all",
        f"{tpu} ssh sato-v5p --worker=all --command 'mkdir -p sato_jax && tar -xzf sato_jax.tgz -C sato_jax "
        "&& cd sato_jax && python3 -m pip install -q -U -r requirements.txt '\\''jax[tpu]'\\'''",
        f"{tpu} ssh sato-v5p --worker=all --command 'cd sato_jax && python3 -m sato_jax.train --config "
        "configs/stage1_tri.yaml --distributed on --resume --no-progress --set checkpoint.dir=gs://b/run "
        "--set train.steps=5 --set name=a\\ b'",
    ]
    script = os.path.join(ROOT, "launch", "tpu_pod.sh")
    args = ["configs/stage1_tri.yaml", "--set", "train.steps=5", "--set", "name=a b"]
    for cmd, extra in (([script, "--dry-run", *args], {}), ([script, *args], {"DRY_RUN": "1"})):
        proc = subprocess.run(cmd, cwd=ROOT, env={**env, **extra}, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.splitlines() == expected, proc.stdout
    assert not (tmp_path / "calls").exists(), "a dry run called gcloud"
    # Without a dry run the same fake gcloud is called (and its failure stops the script).
    proc = subprocess.run([script, *args], cwd=ROOT, env=env, capture_output=True, text=True)
    assert proc.returncode != 0 and (tmp_path / "calls").exists()


def test_slurm_sbatch_uses_the_submitting_environment_when_there_is_no_venv(tmp_path):
    # Submitted from a directory without .venv (sbatch --export=ALL passes the current python on PATH).
    bin_dir, env = _env(
        tmp_path, SLURM_JOB_NODELIST="node1", SLURM_NTASKS="2", SLURM_JOB_NUM_NODES="1",
        SLURM_SUBMIT_DIR=str(tmp_path),
    )  # fmt: skip
    env.pop("VENV", None)
    _fake(bin_dir, "scontrol", "echo node1\n")
    _fake(bin_dir, "srun", 'echo "srun $*" >> "$CALLS"\n')
    cmd = ["bash", os.path.join(ROOT, "launch", "slurm.sbatch"), "configs/tiny.yaml"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert any(c.startswith("srun ") for c in _calls(tmp_path))
    # An explicit VENV that does not exist is an error, not silently ignored.
    proc = subprocess.run(
        cmd, cwd=ROOT, env={**env, "VENV": str(tmp_path / "none")}, capture_output=True, text=True
    )
    assert proc.returncode == 2 and "has no bin/activate" in proc.stderr
