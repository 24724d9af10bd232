"""benchmarks/trainer_run.py: the trainer subprocess of the end-to-end benchmarks and its malloc tunable."""

from __future__ import annotations

import subprocess

from benchmarks import trainer_run


def test_hugepage_env_appends_the_tunable_once_and_keeps_the_others():
    env = trainer_run.hugepage_env({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2", "PATH": "/bin"})
    assert env["GLIBC_TUNABLES"] == f"glibc.malloc.arena_max=2:{trainer_run.HUGEPAGE_TUNABLE}"
    assert env["PATH"] == "/bin"
    assert trainer_run.hugepage_env(env)["GLIBC_TUNABLES"] == env["GLIBC_TUNABLES"]
    assert trainer_run.hugepage_env({})["GLIBC_TUNABLES"] == trainer_run.HUGEPAGE_TUNABLE


class _FinishedTrainer:
    returncode = 0

    def wait(self, timeout=None):
        return 0


def test_run_trainer_starts_the_trainer_with_huge_pages_unless_told_off(monkeypatch):
    envs = []

    def popen(cmd, stdout=None, env=None):
        assert cmd[1:4] == ["-m", "sato_jax.train", "--config"]
        envs.append(env)
        return _FinishedTrainer()

    monkeypatch.setattr(subprocess, "Popen", popen)
    monkeypatch.setenv("GLIBC_TUNABLES", "")
    trainer_run.run_trainer("configs/tiny.yaml", "wd")
    trainer_run.run_trainer("configs/tiny.yaml", "wd", hugepages=False)
    assert envs[0]["GLIBC_TUNABLES"] == trainer_run.HUGEPAGE_TUNABLE
    assert envs[1] is None  # the environment as it is
