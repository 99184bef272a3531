"""Worker pools and task graphs (visirl_compute.workers): ordered results, a killed worker's tasks run again,
errors keep their type, the graph keeps its order, Ray listens on loopback only and stops with the job."""

import os
import sys
import random
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from visirl_compute.workers import GraphTask, PoolConfig, WorkerPool, ray_session, run_graph


class Square:
    """A toy worker: built once per process, many tasks."""

    def __init__(self, k: int):
        self.k, self.built = k, time.monotonic()

    def run(self, x: int, delay: float = 0.0):
        time.sleep(delay)
        return x * self.k, os.getpid()

    def fail(self, x: int):
        raise ValueError(f"task {x} is bad")


def _ray_pids() -> list[int]:
    """Processes of a Ray instance (its servers and workers) that descend from this test process."""
    parent, cmds = {}, {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmds[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ")
            parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue

    def mine(pid: int) -> bool:
        while pid > 1:
            pid = parent.get(pid, 0)
            if pid == os.getpid():
                return True
        return False

    return [p for p, cmd in cmds.items() if mine(p) and (b"/ray/core/src/ray/" in cmd or b"ray::" in cmd
                                                         or b"/ray/_private/workers/" in cmd)]


def _listening(pids: list[int]) -> list[str]:
    """Local addresses (hex, as /proc/net/tcp* writes them) of the TCP sockets these processes listen on."""
    inodes = set()
    for pid in pids:
        with_fd = Path(f"/proc/{pid}/fd")
        try:
            for fd in with_fd.iterdir():
                link = os.readlink(fd)
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    addrs = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # LISTEN
                addrs.append(f[1].split(":")[0])
    return addrs


def _wait_gone(timeout: float = 15.0) -> list[int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end and _ray_pids():
        time.sleep(0.2)
    return _ray_pids()


def test_local_pool_runs_in_process_in_order():
    with WorkerPool(Square, (3,), PoolConfig(workers=1), progress=False) as pool:
        assert pool.pids() == [os.getpid()]
        out = pool.map("run", [(i,) for i in range(5)])
    assert [r for r, _ in out] == [0, 3, 6, 9, 12]


@pytest.mark.slow
def test_two_workers_same_results_a_killed_worker_is_replaced_and_ray_stops():
    tasks = [(i, 0.15) for i in range(12)]
    with WorkerPool(Square, (3,), PoolConfig(workers=2), progress=False) as pool:
        pids = pool.pids()
        assert len(set(pids)) == 2 and os.getpid() not in pids
        # Every server of the local Ray listens on 127.0.0.1 only (hex 0100007F; in tcp6 ::1 or ::ffff:127.0.0.1).
        addrs = _listening(_ray_pids())
        loopback = ("0100007F", "00000000000000000000000001000000", "0000000000000000FFFF00000100007F")
        assert addrs and all(a in loopback for a in addrs), addrs
        killed = []

        def kill_one(i, _result):
            if i == 2 and not killed:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        out = pool.map("run", tasks, on_result=kill_one)
        assert pool.restarts >= 1
        with pytest.raises(ValueError, match="task 4 is bad"):  # a task's own error keeps its type
            pool.map("fail", [(4,)])
    assert [r for r, _ in out] == [3 * i for i in range(12)]  # complete, in task order
    # Tasks handed out after the kill ran on the live and the new worker (task 3 may have finished on the
    # killed one before its result was read).
    assert killed[0] not in {p for _, p in out[4:]}
    assert not _wait_gone(), "a Ray process outlived the pool"


@pytest.mark.slow
def test_graph_respects_dependencies_and_seeds_each_task_alike():
    def draw():
        return random.random(), float(np.random.random())

    order = []
    tasks = [GraphTask("a", draw), GraphTask("b", draw, cpus=2), GraphTask("c", lambda: "c", deps=("a", "b"))]
    local = run_graph(tasks, PoolConfig(workers=1), on_start=order.append, progress=False)
    assert order == ["a", "b", "c"] and local["c"] == "c"
    with ray_session(None, 2):  # one Ray for both graphs below (each would otherwise start its own)
        ray = run_graph(tasks, PoolConfig(workers=2), progress=False)
        # Each task starts from generators seeded by its name, in this process or a worker.
        assert ray["a"] == local["a"] and ray["b"] == local["b"] and local["a"] != local["b"]
        with pytest.raises(ValueError, match="stage x: bad input"):  # a task's error names it, keeps its type
            run_graph([GraphTask("x", _boom)], PoolConfig(workers=2), progress=False)
    assert not _wait_gone()


def _boom():
    raise ValueError("bad input")


def test_the_graph_starts_ready_multi_core_tasks_first_and_only_what_fits():
    from visirl_compute.workers import startable

    def names(waiting, done=(), used=0, running=False, cores=2):
        return [t.name for t in startable(waiting, set(done), cores, used, running)]

    eval_a, eval_b = GraphTask("eval_a", _boom), GraphTask("eval_b", _boom)
    record = GraphTask("record", _boom, cpus=2)
    train = GraphTask("train", _boom, cpus=2, deps=("record",))
    # Listed after two one-core tasks, the two-core recording starts first and takes both cores.
    assert names([eval_a, eval_b, record, train]) == ["record"]
    # One core busy: the recording waits for both, a one-core task takes the free one.
    assert names([eval_a, record], used=1, running=True) == ["eval_a"]
    assert names([eval_a, eval_b, train], done={"record"}) == ["train"]  # its deps done
    assert names([eval_a, eval_b, train]) == ["eval_a", "eval_b"]  # train waits on record: list order
    # A task that needs more cores than there are runs alone on an idle machine.
    assert names([GraphTask("big", _boom, cpus=4), eval_a]) == ["big"]
    assert names([GraphTask("big", _boom, cpus=4)], used=1, running=True) == []


def test_a_stage_log_keeps_a_redrawn_progress_bar_to_a_line_every_interval():
    import io

    from visirl_compute.workers import LogLines

    now = [0.0]
    out = io.StringIO()
    log = LogLines(out, interval=30.0, clock=lambda: now[0])
    log.write("loading frames\n")
    for step in range(1, 101):  # a bar redrawn every second for 100 s, as tqdm does: "\r" + its new state
        now[0] = float(step)
        log.write(f"\rtrain {step}/100")
    log.write("done\n")
    log.close()
    lines = out.getvalue().splitlines()
    # The bar's first state, then one every 30 s, then its last state with what followed on its line.
    assert lines == ["loading frames", "train 1/100", "train 31/100", "train 61/100", "train 91/100",
                     "train 100/100done"]


def test_bad_graphs_are_refused():
    boom = _boom
    with pytest.raises(ValueError, match="not listed before"):
        run_graph([GraphTask("b", boom, deps=("a",)), GraphTask("a", boom)], progress=False)
    with pytest.raises(ValueError):
        PoolConfig(workers=-1)


@pytest.mark.slow
def test_nothing_of_ray_outlives_a_killed_driver():
    """A job SIGKILLed with its local Ray up: the watchdog kills what Ray leaves behind (its agents)."""
    import subprocess
    import sys

    code = ("import time\nfrom visirl_compute.workers import WorkerPool, PoolConfig\n"
            "with WorkerPool(dict, (), PoolConfig(workers=2), progress=False) as p:\n"
            "    print(p.pids(), flush=True)\n    time.sleep(120)\n")
    driver = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert driver.stdout.readline().startswith("[")
        procs = [p for p in _ray_pids() if p != driver.pid]
        assert len(procs) >= 4  # gcs_server, raylet, agents, the two workers
        driver.kill()
        driver.wait()
        end = time.monotonic() + 15
        while time.monotonic() < end and any(Path(f"/proc/{p}").exists() for p in procs):
            time.sleep(0.3)
        alive = [p for p in procs if Path(f"/proc/{p}").exists()
                 and "Z" not in Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]]
        assert not alive, alive
    finally:
        driver.kill()


@pytest.mark.slow
def test_the_local_ray_neither_writes_nor_reads_a_users_auth_token(tmp_path):
    """A user of a token-authenticated cluster (RAY_AUTH_TOKEN_PATH set, Ray's default token mode): a command
    without an address runs on its local Ray, and leaves no ~/.ray/auth_token behind (Ray 2.61's bare ray.init
    writes one, which a later `ray start` on the machine then uses)."""
    import subprocess
    import sys

    token = tmp_path / "cluster_token"
    token.write_text("0" * 64)
    home = tmp_path / "home"
    home.mkdir()
    env = {**os.environ, "HOME": str(home), "RAY_AUTH_TOKEN_PATH": str(token)}
    env.pop("RAY_AUTH_MODE", None)
    code = ("from visirl_compute.workers import ray_session\n"
            "with ray_session(None, 1) as ray:\n"
            "    print(ray.get(ray.remote(lambda: 6 * 7).remote()))\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                         check=False)
    assert out.returncode == 0 and out.stdout.strip().splitlines()[-1] == "42", out.stderr[-2000:]
    assert not (home / ".ray").exists()


def test_ended_ray_sessions_are_pruned_to_the_newest_few(tmp_path):
    from visirl_compute.workers import _OWNER_FILE, _process_start, prune_ray_sessions

    def session(name: str, owner: str | None, age_s: float = 0.0) -> Path:
        d = tmp_path / f"session_2026-01-01_00-00-{name}"
        d.mkdir()
        if owner is not None:
            (d / _OWNER_FILE).write_text(owner)
        os.utime(d, (time.time() - age_s,) * 2)
        return d

    dead = [session(f"0{i}", "999999999 12") for i in range(4)]  # no such process
    live = session("10", f"{os.getpid()} {_process_start(os.getpid())}")
    reused = session("11", f"{os.getpid()} 1")  # this pid, another start time: an ended driver
    young, old = session("12", None), session("13", None, age_s=2 * 86400)
    (tmp_path / "session_latest").symlink_to(live)
    removed = prune_ray_sessions(tmp_path, keep=2)
    # Ended, newest first: old (13), reused (11), dead 03..00; the newest two are kept.
    assert sorted(removed) == sorted(dead)
    assert all(p.exists() for p in (live, young, old, reused)) and not any(p.exists() for p in dead)
    assert (tmp_path / "session_latest").is_symlink()


def test_a_local_graph_writes_each_tasks_log_and_still_prints(tmp_path, capsys):
    def talk():
        print("stage output")
        print("stage warning", file=sys.stderr)
        return 1

    log = tmp_path / "a.log"
    out = run_graph([GraphTask("a", talk, log=str(log))], PoolConfig(workers=1), progress=False)
    assert out == {"a": 1}
    assert log.read_text().splitlines() == ["stage output", "stage warning"]
    seen = capsys.readouterr()
    assert "stage output" in seen.out and "stage warning" in seen.err
