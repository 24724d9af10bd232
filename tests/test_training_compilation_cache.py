"""Where the trainer's persistent compilation cache goes (sato_jax.training.compilation_cache).

That a restart then loads the compiled train step from it is shown from the CLI:
tests/test_train_cli.py::test_sigterm_sigkill_and_a_truncated_checkpoint_then_resume_reproduce_the_uninterrupted_losses.
"""

from __future__ import annotations

import jax

from sato_jax.config import load_config
from sato_jax.training.compilation_cache import use_compilation_cache


def test_the_cache_goes_to_the_workdir_unless_jax_compilation_cache_dir_is_set(tmp_path, monkeypatch):
    train_cfg = load_config(None).train
    assert train_cfg.compilation_cache  # on by default
    before = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "shared"))
    assert use_compilation_cache(train_cfg, str(tmp_path / "run")) == str(tmp_path / "shared")
    assert jax.config.jax_compilation_cache_dir == before  # JAX's own setting, left alone
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    try:
        got = use_compilation_cache(train_cfg, str(tmp_path / "run"))
        assert got == str(tmp_path / "run" / "compilation_cache")
        assert jax.config.jax_compilation_cache_dir == got
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_the_cache_is_off_with_train_compilation_cache_false(tmp_path, monkeypatch):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    train_cfg = load_config(None, ["train.compilation_cache=false"]).train
    before = jax.config.jax_compilation_cache_dir
    assert use_compilation_cache(train_cfg, str(tmp_path)) is None
    assert jax.config.jax_compilation_cache_dir == before
