"""The trainers' shared loop bookkeeping, JSON record and loss plot."""

import json
import re

import pytest

from visirl_compute.training import TrainingLoop, plot_loss, write_record


class _Budget:
    """A thread budget that counts its refreshes and has one change to report."""

    def __init__(self):
        self.refreshes = 0
        self.changes = [[1.5, 2]]

    def refresh(self):
        self.refreshes += 1


def _run(record, budget, start, stop_after, iterations=25, checkpoint_every=7):
    loop = TrainingLoop(record, budget, start, iterations, checkpoint_every, stop_after, "test", progress=False)
    due = []
    for step in loop.steps():
        if loop.finish(float(step)):
            due.append(loop.step)
            loop.account()
    return loop, due


def test_steps_curve_rows_and_checkpoints_of_a_run_stopped_and_resumed():
    record, budget = {"curve": []}, _Budget()
    loop, due = _run(record, budget, 0, stop_after=11)
    assert (loop.step, due, loop.close()) == (11, [7, 11], False)
    assert record["curve"] == [[10, 9.0]]
    assert budget.refreshes == 11
    assert record["thread_changes"] == [[1.5, 2]] and budget.changes == []  # moved into the record once
    seconds = record["seconds"]
    loop, due = _run(record, budget, 11, stop_after=None)
    assert (loop.step, due, loop.close()) == (25, [14, 21, 25], True)
    assert record["curve"] == [[10, 9.0], [20, 19.0], [25, 24.0]]  # every 10 steps and the last
    assert record["seconds"] >= seconds and record["thread_changes"] == [[1.5, 2]]


def test_a_finished_run_takes_no_step():
    loop, due = _run({"curve": []}, _Budget(), 25, stop_after=None)
    assert (loop.step, due, loop.close()) == (25, [], True)


def test_the_record_and_both_kinds_of_loss_plot(tmp_path):
    out = tmp_path / "m.safetensors"
    record = {"curve": [[10, 1.0], [20, 0.5]], "val_curve": [[10, 2.0, 3.0], [20, 1.0, 2.5]]}
    write_record(out, record)
    assert json.loads((tmp_path / "m.json").read_text()) == record
    same_axes = plot_loss(out, record, "t", "loss", [(1, "o-", "held out")], train_label="train")
    assert same_axes == tmp_path / "m_loss.png" and same_axes.stat().st_size > 1000
    beside = plot_loss(tmp_path / "n.safetensors", record, "t", "loss", [(1, "o-", "a"), (2, "s-", "b")],
                       val_panel=("held out", "error"))
    assert beside.stat().st_size > 1000
    empty = plot_loss(tmp_path / "e.safetensors", {"curve": [], "val_curve": []}, "t", "loss", [(1, "o-", "a")])
    assert empty.exists()


@pytest.mark.parametrize("postfix_every, shown", [(1, ["0.200", "0.300", "0.400"]), (2, ["0.300"])])
def test_the_progress_bar_counts_every_step_and_shows_the_loss_every_few(capsys, postfix_every, shown):
    loop = TrainingLoop({"curve": []}, _Budget(), 2, 5, 100, None, "test", postfix_every=postfix_every,
                        postfix_format=".3f")
    for step in loop.steps():
        loop.finish(0.1 * step)
    assert loop.bar.n == 5 and loop.close()
    err = capsys.readouterr().err
    assert "5/5" in err
    assert list(dict.fromkeys(re.findall(r"loss=([0-9.]+)", err))) == shown
