"""MFU, goodput and profiles of a real (smallest-model) training run: loop + observability hooks.

One module fixture trains it twice: a run that is stopped after step 3, its newest checkpoint then
removed (as if it had been killed after step 3 with the last checkpoint at step 2), and the run
resumed to step 5. The train data sleep in ``next`` so the wait shows up in goodput.
"""

from __future__ import annotations

import glob
import gzip
import json
import shutil
import time

import pytest
from train_helpers import SMALL_RUN

from sato_jax import train as train_cli
from sato_jax.config import load_config
from sato_jax.model.flops import model_flops_per_step
from sato_jax.training import throughput
from sato_jax.training.device_peaks import peak_per_device
from sato_jax.training.goodput import PARTS
from sato_jax.training.loop import run_training, sato_dataset
from sato_jax.training.preemption import StopRequest

# The module fixture trains twice (~20 s on the 2-core VM): one xdist worker (--dist loadgroup)
# runs the whole module, so it is built once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("train_observe")]

SLEEP_S = 0.2  # per train batch drawn
CFG = SMALL_RUN + ["train.steps=5", "checkpoint.every=2", "train.profile_steps='2:3'"]


class SleepyData:
    """Dataset factory: the train split sleeps ``SLEEP_S`` in each ``next``; the stop (as SIGTERM
    would) is requested while batch ``stop_at`` is drawn. Counts what it draws in ``drawn``."""

    def __init__(self, stop: StopRequest | None = None, stop_at: int = 0):
        self.stop, self.stop_at, self.drawn = stop, stop_at, 0

    def __call__(self, cfg, split):
        inner = sato_dataset(cfg, split)
        if split != "train":
            return inner
        outer = self

        class Sleepy:
            def __next__(self):
                outer.drawn += 1
                if outer.drawn == outer.stop_at:
                    outer.stop.request("SIGTERM")
                time.sleep(SLEEP_S)
                return next(inner)

            def get_state(self):
                return inner.get_state()

            def set_state(self, state):
                inner.set_state(state)

            def close(self):
                inner.close()

        return Sleepy()


def _records(path) -> list[dict]:
    return [json.loads(line) for line in open(path)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("observe")
    cfg = load_config("configs/tiny.yaml", CFG)
    seen = []  # the compiled step the MFU fields read its FLOPs from
    with pytest.MonkeyPatch.context() as patch:
        original = throughput.compiled_flops_per_device
        patch.setattr(throughput, "compiled_flops_per_device", lambda c: seen.append(c) or original(c))
        stop = StopRequest()
        first_data = SleepyData(stop, stop_at=3)
        first = run_training(cfg, str(workdir), stop=stop, dataset_factory=first_data, print_logs=False)
        interrupted = _records(workdir / "metrics.jsonl")
        shutil.rmtree(workdir / "checkpoints" / "3")  # killed after step 3: the last checkpoint is step 2
        second = run_training(cfg, str(workdir), resume=True, dataset_factory=SleepyData(), print_logs=False)
    return {
        "workdir": workdir,
        "cfg": cfg,
        "first": first,
        "first_drawn": first_data.drawn,
        "second": second,
        "interrupted": interrupted,
        "final": _records(workdir / "metrics.jsonl"),
        "compiled": seen,
    }


def _train_records(records):
    return [r for r in records if "loss" in r]


def test_every_train_record_has_mfu_hfu_and_throughput_per_device_from_its_step_time(runs):
    cfg, (compiled, *_) = runs["cfg"], runs["compiled"]
    peak = peak_per_device("cpu", "cpu", 1).flops_per_s  # measured once per process: the run's figure
    compiled_flops = compiled.cost_analysis()["flops"]  # the step the loop ran, per device (one here)
    model_flops = model_flops_per_step(cfg, cfg.train.batch_size)
    for record in _train_records(runs["final"]):
        step_time = record["step_time_s"]
        assert record["mfu"] == pytest.approx(model_flops / step_time / peak, rel=1e-9)
        assert record["hfu"] == pytest.approx(compiled_flops / step_time / peak, rel=1e-9)
        assert record["tflops_per_device_per_s"] == pytest.approx(model_flops / step_time / 1e12, rel=1e-9)
        assert record["tokens_per_s_per_device"] == pytest.approx(record["tokens_per_s"], rel=1e-9)
    assert record["hfu"] > record["mfu"] > 0  # backward, AdamW: XLA counts more than the model's matmuls


def test_goodput_shares_add_up_to_one_in_every_record_and_data_wait_holds_the_sleeps(runs):
    records = [r for r in runs["interrupted"] + runs["final"] if "goodput" in r]
    assert records and all(tuple(r["goodput"]) == PARTS for r in records)
    for r in records:
        assert sum(r["goodput"].values()) == pytest.approx(1.0, abs=0.01)
        assert sum(r["goodput_s"].values()) == pytest.approx(r["wall_s"], rel=0.01)
    first_end = [r for r in runs["interrupted"] if "goodput" in r][-1]
    assert first_end["goodput_s"]["data_wait"] >= runs["first_drawn"] * SLEEP_S
    assert first_end["goodput_s"]["compile"] > 0 and first_end["goodput_s"]["checkpoint"] > 0


def test_a_resumed_run_carries_the_accounts_and_reports_the_time_lost_after_its_checkpoint(runs):
    at_checkpoint = [r for r in runs["interrupted"] if r["step"] == 2 and "wall_s" in r][-1]
    last_before_kill = [r for r in runs["interrupted"] if "wall_s" in r][-1]
    assert runs["second"].start_step == 2 and runs["second"].final_step == 5
    lost = last_before_kill["wall_s"] - at_checkpoint["wall_s"]
    resumed = [r for r in runs["final"] if r["step"] > 2 and "goodput" in r]
    assert resumed and all(r["lost_to_restart_s"] == pytest.approx(lost) and lost > 0 for r in resumed)
    assert all(r["wall_s"] > at_checkpoint["wall_s"] for r in resumed)  # the wall time goes on


def test_profile_steps_write_a_trace_of_exactly_those_steps(runs):
    profile = runs["workdir"] / "profile"
    assert glob.glob(str(profile / "plugins" / "profile" / "*" / "*.xplane.pb"))  # what xprof reads
    (trace,) = glob.glob(str(profile / "plugins" / "profile" / "*" / "perfetto_trace.json.gz"))
    events = json.load(gzip.open(trace))["traceEvents"]
    steps = sorted(int(e["args"]["step_num"]) for e in events if e.get("name") == "train")
    assert steps == [2, 3]  # the resumed run started past step 2: it wrote none


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        (["--profile-steps", "5:3"], "need 1 <= A <= B"),
        (["--profile-steps", "2:9"], "ends past the last step (train.steps=5)"),
        (["--profile-steps", "two"], "must be 'A:B'"),
        (["--set", "train.profile_steps=2:3"], "quote the range"),  # YAML: the base-60 number 123
    ],
)
def test_a_bad_profile_range_is_one_error_line_and_exit_2(flag, message, capsys, tmp_path):
    argv = [
        "--config",
        "configs/tiny.yaml",
        "--set",
        "train.steps=5",
        "--workdir",
        str(tmp_path / "w"),
        *flag,
    ]
    assert train_cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]
    assert not (tmp_path / "w").exists()
