"""The thread policy's ledger (visirl_compute.threads): alone a process keeps its threads; with others it
takes its share; dead processes do not count."""

import subprocess
import sys
import time

import pytest

from visirl_compute.threads import ThreadBudget


@pytest.fixture
def ledger(tmp_path, monkeypatch):
    monkeypatch.setenv("VISIRL_THREAD_LEDGER", str(tmp_path / "ledger"))
    return tmp_path / "ledger"


def test_alone_a_process_keeps_what_it_asked_for(ledger):
    b = ThreadBudget(2, machine_cores=2)
    assert b.share() == 2 and b.refresh(force=True) == 2 and not b.changes
    b.close()
    assert not list(ledger.iterdir())


def test_beside_another_job_both_take_their_share_and_a_dead_one_stops_counting(ledger):
    import torch

    b = ThreadBudget(2, interval=0.0, machine_cores=2)
    b.refresh(force=True)
    # Another job (a live process) wants 2 threads too: 4 wanted on 2 cores -> 1 each.
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        start = open(f"/proc/{other.pid}/stat").read().rsplit(")", 1)[1].split()[19]
        (ledger / f"{other.pid}-{start}").write_text("2")
        assert b.refresh() == 1 and torch.get_num_threads() == 1
        assert b.changes and b.changes[-1][1] == 1
    finally:
        other.kill()
        other.wait()
    time.sleep(0.1)
    assert b.refresh() == 2 and torch.get_num_threads() == 2  # the other job ended: back to 2
    assert len(list(ledger.iterdir())) == 1  # its stale entry was removed
    (ledger / "999999999-123").write_text("8")  # a pid that does not exist
    assert b.share() == 2
    b.close()


def test_many_wants_on_few_cores_never_go_below_one(ledger):
    b = ThreadBudget(1, machine_cores=1)
    (ledger / "x").write_text("junk")  # not an entry: removed, not counted
    assert b.share() == 1 and not (ledger / "x").exists()
    b.close()
