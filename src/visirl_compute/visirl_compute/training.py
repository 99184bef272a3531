"""What every resumable trainer does around its own step: the loop's bookkeeping, the JSON record, the loss plot.

`TrainingLoop` counts the steps from where a checkpoint left off, adds a curve row (step, loss) every
`curve_every` steps and at the last, drives the progress bar and its loss postfix, says when a checkpoint is due
(every `checkpoint_every` steps and where this call stops) and keeps the seconds trained (and the thread
budget's changes) in the record across resumes. It touches no model and draws no random number, so a trainer's
weights depend only on what the trainer does in each step.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from visirl_compute.files import write_json_atomic


class TrainingLoop:
    """See the module docstring. Use:

        loop = TrainingLoop(record, budget, step, cfg.iterations, cfg.checkpoint_every, stop_after, "train x")
        for step in loop.steps():
            loss = ...  # one optimiser step
            if loop.finish(loss):
                ...  # validation rows into the record
                loop.account()
                save_checkpoint(..., loop.step, ..., extra={"record": record})
        if loop.close():  # complete (not stopped by stop_after)
            write_record(out, record)
    """

    def __init__(self, record: dict, budget, step: int, iterations: int, checkpoint_every: int,
                 stop_after: int | None, desc: str, progress: bool = True, curve_every: int = 10,
                 postfix_every: int = 1, postfix_format: str = ".5f"):
        from tqdm import tqdm

        self.record, self.budget = record, budget
        self.step, self.iterations, self.checkpoint_every = step, iterations, checkpoint_every
        self.end = iterations if stop_after is None else min(iterations, stop_after)
        self.curve_every, self.postfix_every, self.postfix_format = curve_every, postfix_every, postfix_format
        self.bar = tqdm(total=iterations, initial=step, desc=desc, unit="it", disable=not progress, file=sys.stderr)
        self.t0 = time.monotonic()

    def steps(self) -> Iterator[int]:
        """The steps this call runs, each after a refresh of the thread budget; `finish` ends each one."""
        while self.step < self.end:
            self.budget.refresh()
            yield self.step

    def finish(self, loss: float) -> bool:
        """Count the step just taken (its loss to the curve and the bar); True when a checkpoint is due."""
        self.step += 1
        if self.step % self.curve_every == 0 or self.step == self.iterations:
            self.record["curve"].append([self.step, loss])
        self.bar.update(1)
        if self.step % self.postfix_every == 0:
            self.bar.set_postfix(loss=f"{loss:{self.postfix_format}}")
        return self.step % self.checkpoint_every == 0 or self.step == self.end

    def account(self) -> None:
        """Before a checkpoint: the seconds since the last one, and the thread changes, into the record."""
        record = self.record
        record["seconds"] = record.get("seconds", 0.0) + time.monotonic() - self.t0
        if self.budget.changes:  # another job shared the machine: when the threads changed
            record["thread_changes"] = record.get("thread_changes", []) + self.budget.changes
            self.budget.changes = []
        self.t0 = time.monotonic()

    def close(self) -> bool:
        """Close the progress bar; whether the training is complete (False: this call stopped at stop_after)."""
        self.bar.close()
        return self.step >= self.iterations


def write_record(out: Path, record: dict) -> None:
    """The record beside the checkpoint `out`: <stem>.json."""
    write_json_atomic(out.with_suffix(".json"), record)


def plot_loss(out: Path, record: dict, title: str, ylabel: str, val_lines: list[tuple[int, str, str]],
              train_label: str | None = None, val_panel: tuple[str, str] | None = None) -> Path:
    """<stem>_loss.png beside the checkpoint `out`: the record's "curve" (iteration, loss) on a log scale, and a
    line per (column, style, label) of `val_lines` from its "val_curve" rows, on the same axes or, where
    val_panel = (title, ylabel), on a panel beside them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 if val_panel else 1, figsize=(10 if val_panel else 6, 3.5), dpi=120,
                             squeeze=False)
    ax, vx = axes[0, 0], axes[0, -1]
    curve, val = np.asarray(record["curve"]), np.asarray(record["val_curve"])
    if len(curve):
        ax.plot(curve[:, 0], curve[:, 1], lw=0.8, label=train_label)
    _axes_text(ax, title, ylabel)
    ax.set_yscale("log")
    for column, style, label in val_lines if len(val) else []:
        vx.plot(val[:, 0], val[:, column], style, label=label)
    if val_panel:
        _axes_text(vx, *val_panel)
    if vx.get_legend_handles_labels()[0]:
        vx.legend(fontsize=8 if val_panel else None)
    fig.tight_layout()
    path = out.with_name(out.stem + "_loss.png")
    fig.savefig(path)
    plt.close(fig)
    return path


def _axes_text(ax, title: str, ylabel: str) -> None:
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
