"""Goodput accounting (sato_jax.training.goodput): shares of the wall time, the hooks, a restart's loss."""

from __future__ import annotations

import json
import time
import types

import pytest

from sato_jax.training.goodput import (
    PARTS,
    GoodputHook,
    GoodputLedger,
    GoodputRecordHook,
    PreviousSession,
    TimedHook,
    previous_session,
)
from sato_jax.training.hooks import Hook, StepInfo


def _info(step: int, total: int = 10, **fields) -> StepInfo:
    defaults = dict(state={}, metrics={}, batch_tokens=8, losses={}, interval_start=0.0)
    return StepInfo(step=step, total=total, **{**defaults, **fields})


class Log:
    def __init__(self):
        self.records = []

    def write(self, record):
        self.records.append(record)


def test_the_six_shares_add_up_to_one_and_other_is_what_the_parts_leave():
    ledger = GoodputLedger(start=100.0)
    ledger.add("compile", 2.0)
    ledger.add("step", 5.0)
    ledger.add("data_wait", 1.0)
    fields = ledger.record_fields(now=110.0)
    assert tuple(fields["goodput"]) == PARTS
    assert fields["goodput"] == pytest.approx(
        {"compile": 0.2, "data_wait": 0.1, "step": 0.5, "checkpoint": 0.0, "eval": 0.0, "other": 0.2}
    )
    assert sum(fields["goodput"].values()) == pytest.approx(1.0)
    assert fields["goodput_s"]["other"] == pytest.approx(2.0) and fields["wall_s"] == pytest.approx(10.0)
    assert ledger.summary(now=110.0).startswith("goodput: 50.0 % step, 20.0 % compile, 20.0 % other")


def test_a_resumed_ledger_carries_the_earlier_accounts_and_reports_the_lost_time():
    earlier = PreviousSession({"compile": 3.0, "step": 4.0}, wall_s=10.0, lost_to_restart_s=1.5)
    ledger = GoodputLedger(start=0.0, previous=earlier)
    ledger.add("step", 6.0)
    fields = ledger.record_fields(now=10.0)
    assert fields["wall_s"] == pytest.approx(20.0)
    assert fields["goodput_s"]["step"] == pytest.approx(10.0) and fields["goodput_s"]["compile"] == 3.0
    assert fields["lost_to_restart_s"] == 1.5
    assert ledger.summary(now=10.0).endswith("; 1.5 s lost to a restart")


def test_previous_session_counts_the_time_spent_after_the_resumed_checkpoint_as_lost(tmp_path):
    path = tmp_path / "metrics.jsonl"

    def record(step, wall, lost=0.0):
        return {"step": step, "goodput_s": {"step": wall / 2}, "wall_s": wall, "lost_to_restart_s": lost}

    rows = [record(2, 10.0, lost=0.5), {"step": 3, "eval_loss": 1.0}, record(4, 14.0), record(6, 21.0)]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"step": 7, "wa')  # killed mid-line
    previous = previous_session(str(path), resumed_at=4)
    assert previous == PreviousSession({"step": 7.0}, 14.0, lost_to_restart_s=0.0 + 21.0 - 14.0)
    assert previous_session(str(path), resumed_at=2).lost_to_restart_s == pytest.approx(0.5 + 11.0)
    assert previous_session(str(path), resumed_at=1) is None  # nothing on record that early
    assert previous_session(str(tmp_path / "missing.jsonl"), resumed_at=4) is None


def test_goodput_hooks_add_the_loop_times_and_each_wrapped_hooks_run_time():
    class Sleeps(Hook):
        restarts_interval = True

        def run(self, info):
            time.sleep(0.05)

    ledger = GoodputLedger(start=time.perf_counter())
    GoodputHook(ledger).run(_info(1, times={"data_wait": 0.25, "compile": 1.0, "step": 0.5}))
    timed = TimedHook(Sleeps(), ledger, "checkpoint")
    timed.run(_info(1))
    assert timed.restarts_interval  # the wrapped hook's interval rule is kept
    assert ledger.measured["data_wait"] == 0.25 and ledger.measured["compile"] == 1.0
    assert ledger.measured["step"] == 0.5 and 0.05 <= ledger.measured["checkpoint"] < 0.5


def test_the_record_hook_writes_at_checkpoint_steps_the_last_and_a_stop_and_says_the_summary_at_the_end():
    ledger, log, lines = GoodputLedger(start=time.perf_counter()), Log(), []
    hook = GoodputRecordHook(ledger, log, lines.append, checkpoint_every=4)
    due = [s for s in range(1, 11) if hook.due(_info(s))]
    assert due == [4, 8, 10] and hook.due(_info(3, stop_reason="SIGTERM"))
    for step in due:
        hook.run(_info(step))
    assert [r["step"] for r in log.records] == [4, 8, 10]
    assert set(log.records[0]) == {"step", "goodput", "goodput_s", "wall_s", "lost_to_restart_s"}
    assert len(lines) == 1 and lines[0].startswith("goodput: ")


def test_the_record_hook_writes_no_second_record_of_a_step_the_log_hook_logged():
    ledger, log = GoodputLedger(start=time.perf_counter()), Log()
    log_hook = types.SimpleNamespace(last_logged=8)  # the LogHook's record of step 8 holds the accounts
    hook = GoodputRecordHook(ledger, log, lambda line: None, checkpoint_every=4, log_hook=log_hook)
    hook.run(_info(4))
    hook.run(_info(8))
    assert [r["step"] for r in log.records] == [4]
