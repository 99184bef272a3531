"""Episodes and stages as tasks on worker processes (Ray), local by default (no rclpy here).

`WorkerPool` holds `workers` copies of one worker object, each built once in a process of its own (a simulator
and models loaded once, many episodes run), and maps tasks over them: results come back in the order of the
tasks whatever worker ran them, and the tasks of a worker that dies are run again on a fresh one. With one
worker and no cluster address it runs in this process, without Ray: the serial run, and what the parallel run
is compared with. `run_graph` runs a graph of tasks (the pipeline's stages), each with its thread budget,
as soon as their dependencies are done.

Ray is started for the job and stopped with it (`ray.init` with this machine's cores, every server on the
loopback interface, no dashboard, no usage reports), or joined at `--ray-address` (a cluster whose nodes run
the same checkout at the same path). Without an address the job's Ray is always a new instance of its own,
whatever runs on the machine: a cluster started with `ray start`, its stale record, or RAY_ADDRESS in the
environment are never joined. Its session folders live in a folder of visirl's (`local_ray_dir`), where those
of finished jobs are pruned to the newest few. Threads: see `apply_thread_policy`.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

# Environment of a local Ray instance: servers on 127.0.0.1 only (Ray otherwise binds every interface and
# resolves "127.0.0.1" to the node's external address), nothing reported home.
RAY_LOCAL_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0", "RAY_worker_niceness": "0",
                 "RAY_DEDUP_LOGS": "0"}

LOCAL_AUTH_ENV = {"RAY_AUTH_MODE": "disabled"}
"""Authentication of the local Ray instance (loopback only, one command's): none (Ray 2.61 defaults to tokens)."""


def machine_cores() -> int:
    """CPU cores this process may run on."""
    from visirl_compute.threads import cores

    return cores()


def apply_thread_policy(threads: int):
    """Set this process's torch CPU threads from its budget (`threads`, shared with the other visirl jobs on
    the machine: visirl_compute.threads) and keep one inter-op thread; the environment its children inherit says
    the same (OMP_NUM_THREADS, MKL_NUM_THREADS). Returns the process's ThreadBudget."""
    import torch

    from visirl_compute.threads import process_budget

    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    budget = process_budget(int(threads))
    with contextlib.suppress(RuntimeError):  # only settable before the first inter-op work
        torch.set_num_interop_threads(1)
    os.environ.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    return budget


@dataclass(frozen=True)
class PoolConfig:
    """How a job spreads its tasks over worker processes."""

    workers: int = 0
    """Worker processes; 0: one per core of this machine (`machine_cores`), or the cluster's CPUs with an
    address. 1 without an address runs in this process, without Ray."""
    address: str | None = None
    """A running Ray cluster to join (`ray start --head` prints it, e.g. 10.0.0.5:6379); None: a local Ray
    instance for this job only, stopped when it ends."""
    threads: int = 1
    """torch CPU threads of each worker (its thread budget, `apply_thread_policy`)."""
    retries: int = 2
    """Times a task is run again after its worker died before the job fails."""

    def __post_init__(self) -> None:
        if self.workers < 0 or self.threads < 1 or self.retries < 0:
            raise ValueError("PoolConfig: workers >= 0, threads >= 1, retries >= 0")

    @property
    def local(self) -> bool:
        """In this process, without Ray."""
        return self.address is None and self.resolved_workers() == 1

    def resolved_workers(self) -> int:
        if self.workers:
            return self.workers
        if self.address is None:
            return max(1, machine_cores() // self.threads)
        import ray

        return max(1, int(ray.cluster_resources().get("CPU", 1)) // self.threads)


def add_pool_flags(p) -> None:
    """--workers and --ray-address (visirl_compute.workers.PoolConfig)."""
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes the episodes are spread over (0: one per core of this machine, or of the "
                        "cluster with --ray-address; 1: in this process, without Ray). Every episode and the report "
                        "are the same whatever the number (default %(default)s)")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="join this running Ray cluster (e.g. 10.0.0.5:6379; its nodes run this checkout at the same "
                        "path) instead of starting a local Ray for this command")


def pool_from_args(args, threads: int = 1) -> "PoolConfig":
    """The PoolConfig of --workers / --ray-address; ValueError for bad values."""
    return PoolConfig(workers=args.workers, address=args.ray_address, threads=threads)


class WorkerDied(RuntimeError):
    """A task's worker died more often than PoolConfig.retries allows."""


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: int):
    """Ray for the `with` block: joins `address`, or starts a local instance with `num_cpus` CPUs (loopback
    only) and stops it afterwards. Nested use joins the instance already running."""
    os.environ.update(RAY_LOCAL_ENV)  # before `import ray`: read at import and by the processes it starts
    if address is None:
        # The local instance listens on loopback only and is this command's alone: no token authentication, so
        # it never writes ~/.ray/auth_token nor reads the token of a cluster the user runs (RAY_AUTH_TOKEN_PATH,
        # which must match a server's token). Joining a cluster keeps the user's settings.
        os.environ.update(LOCAL_AUTH_ENV)
        for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
            os.environ.pop(name, None)
    import ray

    if ray.is_initialized():
        yield ray
        return
    kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=True, logging_level="ERROR")
    watchdog = None
    if address is None:
        temp = local_ray_dir()
        prune_ray_sessions(temp)
        # "local": a new instance even where `ray start` left a cluster (or its record) or RAY_ADDRESS is set
        ray.init(address="local", num_cpus=num_cpus, _node_ip_address="127.0.0.1", _temp_dir=str(temp), **kwargs)
        _claim_session(ray)
        watchdog = _start_watchdog()
    else:
        ray.init(address=address, **kwargs)
    try:
        yield ray
    finally:
        ray.shutdown()
        if watchdog is not None:
            watchdog.terminate()
            watchdog.wait()


KEEP_RAY_SESSIONS = 3
"""Session folders of finished local Ray instances kept (their logs) in `local_ray_dir`; older ones are removed."""

_OWNER_FILE = "visirl_driver"


def local_ray_dir() -> Path:
    """The temp folder of the local Ray instances visirl starts (`_temp_dir`): one per user, apart from Ray's
    default (/tmp/ray), where a `ray start` cluster keeps its sessions and its address record."""
    import tempfile

    path = Path(tempfile.gettempdir()) / f"visirl_ray_{os.getuid()}"
    path.mkdir(mode=0o700, exist_ok=True)
    return path


def _process_start(pid: int) -> str | None:
    """A process's start time (clock ticks since boot), None if it is not running: a pid and its start time
    name one process, even after the pid is reused."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _claim_session(ray) -> None:
    """Write this driver's pid and start time into its Ray session folder (what `prune_ray_sessions` reads)."""
    try:
        session = Path(ray._private.worker._global_node.get_session_dir_path())
    except AttributeError:  # another Ray layout: the folder is pruned by age instead
        return
    (session / _OWNER_FILE).write_text(f"{os.getpid()} {_process_start(os.getpid())}\n")


def _session_alive(session: Path, max_age_s: float) -> bool:
    try:
        pid, start = (session / _OWNER_FILE).read_text().split()
    except (OSError, ValueError):  # not claimed (yet): alive while young
        return time.time() - session.stat().st_mtime < max_age_s
    return _process_start(int(pid)) == start


def prune_ray_sessions(temp: Path, keep: int = KEEP_RAY_SESSIONS, max_age_s: float = 86400.0) -> list:
    """Remove the session folders in `temp` whose driver has ended, all but the newest `keep` of them; a
    folder no driver claimed counts as running for `max_age_s`. Returns the removed folders."""
    import shutil

    sessions = sorted((p for p in temp.glob("session_*") if p.is_dir() and not p.is_symlink()),
                      key=lambda p: p.name, reverse=True)
    ended = [p for p in sessions if not _session_alive(p, max_age_s)]
    removed = ended[keep:]
    for p in removed:
        shutil.rmtree(p, ignore_errors=True)
    return removed


# Ray's servers are this process's descendants, but its agents outlive a driver that is SIGKILLed (they are
# re-parented to init). The watchdog notes every descendant of the driver and, once the driver is gone
# without stopping Ray, kills those still running (same pid and start time).
_WATCHDOG = r"""
import os, signal, sys, time
driver = int(sys.argv[1])
def table():
    parent, start = {}, {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                f = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()
                parent[int(d)], start[int(d)] = int(f[1]), f[19]
            except (OSError, IndexError, ValueError):
                pass
    return parent, start
seen = {}
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
while True:
    parent, start = table()
    if driver not in parent:
        break
    for pid in parent:
        p = pid
        while p > 1 and p != driver:
            p = parent.get(p, 0)
        if p == driver and pid != os.getpid():
            seen[pid] = start[pid]
    time.sleep(1.0)
_, start = table()
for pid, t in seen.items():
    if start.get(pid) == t:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
"""


def _start_watchdog():
    import subprocess

    return subprocess.Popen([sys.executable, "-c", _WATCHDOG, str(os.getpid())], stdin=subprocess.DEVNULL,
                            start_new_session=True)


class _Host:
    """The object a Ray actor holds: the worker, built once with its thread budget."""

    def __init__(self, factory: Callable, args: tuple, threads: int):
        apply_thread_policy(threads)
        self.obj = factory(*args)

    def call(self, method: str, args: tuple):
        return getattr(self.obj, method)(*args)

    def pid(self) -> int:
        return os.getpid()

    def close(self) -> None:
        """Before the pool kills this worker: its object's close() and its entry in the thread ledger (so a job
        started right after the pool does not see a dying worker's share)."""
        from visirl_compute.threads import release

        try:
            close = getattr(self.obj, "close", None)
            if close is not None:
                close()
        finally:
            release()


class WorkerPool:
    """`workers` instances of `factory(*args)`, each in a process of its own; `map(method, tasks)` calls
    `worker.method(*task)` for every task and returns the results in task order. Use as a context manager
    (the workers and a local Ray stop at its end)."""

    def __init__(self, factory: Callable, args: tuple = (), cfg: PoolConfig | None = None, desc: str = "tasks",
                 progress: bool = True):
        self.factory, self.args, self.cfg = factory, tuple(args), cfg or PoolConfig()
        self.desc, self.progress = desc, progress
        self._stack = contextlib.ExitStack()
        self._local = None
        self._actors: list = []
        self.restarts = 0  # workers replaced after dying
        self.n = 1

    def __enter__(self) -> "WorkerPool":
        if self.cfg.local:
            apply_thread_policy(self.cfg.threads)
            self._local = self.factory(*self.args)
            return self
        cpus = max(machine_cores(), self.cfg.workers * self.cfg.threads)  # a local Ray with room for every worker
        ray = self._ray = self._stack.enter_context(ray_session(self.cfg.address, cpus))
        self.n = self.cfg.resolved_workers()
        self._remote = ray.remote(num_cpus=self.cfg.threads, max_restarts=0)(_Host)
        self._actors = [self._new_actor() for _ in range(self.n)]
        try:
            self.pids()  # every worker built: an error in the factory is reported here, once
        except Exception as exc:
            self.__exit__(None, None, None)
            raise RuntimeError(f"{self.desc}: the workers could not start: {_last_line(exc)}") from None
        return self

    def __exit__(self, *exc) -> None:
        if self._actors:
            with contextlib.suppress(Exception):  # a dead or hung worker is killed all the same
                self._ray.get([a.close.remote() for a in self._actors], timeout=30)
        for a in self._actors:
            with contextlib.suppress(Exception):
                self._ray.kill(a)
        self._actors = []
        close = getattr(self._local, "close", None)
        if close is not None:
            close()
        self._stack.close()

    def _new_actor(self):
        return self._remote.remote(self.factory, self.args, self.cfg.threads)

    def pids(self) -> list[int]:
        """The worker processes (this process's pid when local)."""
        if self._local is not None:
            return [os.getpid()]
        return self._ray.get([a.pid.remote() for a in self._actors])

    def map(self, method: str, tasks: list[tuple], on_result: Callable[[int, Any], None] | None = None) -> list:
        """Results of `worker.method(*task)` in task order. `on_result(index, result)` sees each as it
        arrives. An exception raised by a task is raised here; a task whose worker died runs again on a fresh
        worker (WorkerDied after PoolConfig.retries such deaths)."""
        from tqdm import tqdm

        tasks = [tuple(t) for t in tasks]
        results: list = [None] * len(tasks)
        bar = tqdm(total=len(tasks), desc=self.desc, unit="task", disable=not self.progress, file=sys.stderr)
        try:
            if self._local is not None:
                for i, t in enumerate(tasks):
                    results[i] = getattr(self._local, method)(*t)
                    bar.update(1)
                    if on_result is not None:
                        on_result(i, results[i])
                return results
            self._map_ray(method, tasks, results, bar, on_result)
            return results
        finally:
            bar.close()

    def _map_ray(self, method, tasks, results, bar, on_result) -> None:
        from ray.exceptions import RayActorError, RayTaskError, WorkerCrashedError

        ray = self._ray
        queue, deaths = deque(range(len(tasks))), [0] * len(tasks)
        running: dict = {}  # object ref -> (worker slot, task index)
        idle = deque(range(len(self._actors)))
        while queue or running:
            while queue and idle:
                slot, i = idle.popleft(), queue.popleft()
                running[self._actors[slot].call.remote(method, tasks[i])] = (slot, i)
            done, _ = ray.wait(list(running), num_returns=1)
            slot, i = running.pop(done[0])
            try:
                results[i] = ray.get(done[0])
            except RayTaskError as exc:
                raise _cause(exc) from None
            except (RayActorError, WorkerCrashedError):
                deaths[i] += 1
                if deaths[i] > self.cfg.retries:
                    raise WorkerDied(f"{self.desc}: task {i} {tasks[i]}: its worker died {deaths[i]} times") from None
                print(f"{self.desc}: a worker died during task {i}; running it again on a new worker",
                      file=sys.stderr)
                self._replace(slot)
                queue.appendleft(i)
                idle.append(slot)
                continue
            idle.append(slot)
            bar.update(1)
            if on_result is not None:
                on_result(i, results[i])

    def _replace(self, slot: int) -> None:
        """A new worker in `slot`; the tasks still running on the dead one fail and are queued again."""
        with contextlib.suppress(Exception):
            self._ray.kill(self._actors[slot])
        self._actors[slot] = self._new_actor()
        self.restarts += 1


@dataclass
class GraphTask:
    """One node of `run_graph`: `fn()` once every task in `deps` is done, on `cpus` cores (its torch
    threads); `log` (a path) gets its stdout / stderr (run locally, they also reach the terminal)."""

    name: str
    fn: Callable[[], Any]
    deps: tuple[str, ...] = ()
    cpus: int = 1
    log: str | None = None

    @property
    def seed(self) -> int:
        """The global generators (random, numpy, torch) are seeded with this before the task runs, so that
        what a task leaves in them (and a checkpoint saves) does not depend on what ran before it in the same
        process."""
        import zlib

        return zlib.crc32(self.name.encode())


class _Tee:
    """A text stream that writes to two (the terminal and a stage's log)."""

    def __init__(self, *streams):
        self.streams = streams

    def write(self, text: str) -> int:
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self) -> None:
        for s in self.streams:
            s.flush()

    def isatty(self) -> bool:
        return bool(getattr(self.streams[0], "isatty", lambda: False)())


class LogLines:
    """A text stream into a log file that keeps progress bars readable: a line that is rewritten in place
    (carriage returns, as tqdm redraws its bar) is written when it ends, and meanwhile at most once every
    `interval` seconds, as a line of its own; every other line is written as it comes."""

    def __init__(self, stream, interval: float = 30.0, clock: Callable[[], float] = time.monotonic):
        self.stream, self.interval, self.clock = stream, float(interval), clock
        self.pending = ""  # the latest state of the line being redrawn
        self.last = -float("inf")

    def write(self, text: str) -> int:
        for part in re.split(r"(\r|\n)", text):
            if part == "\n":
                self.stream.write(self.pending + "\n")
                self.pending = ""
            elif part == "\r":
                now = self.clock()
                if self.pending.strip() and now - self.last >= self.interval:
                    self.stream.write(self.pending + "\n")
                    self.last = now
                self.pending = ""
            else:
                self.pending += part
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def close(self) -> None:
        """Write what the last redraw left (a bar's final state)."""
        if self.pending.strip():
            self.stream.write(self.pending + "\n")
        self.pending = ""
        self.stream.flush()

    def isatty(self) -> bool:
        return False


def _run_task(fn: Callable, cpus: int, log: str | None, seed: int = 0, tee: bool = False):
    """A graph task on a worker: its thread budget, seeded global generators, its output into `log` (with `tee`,
    also where it went before: a local run's terminal); returns (result, seconds)."""
    import random

    import numpy as np
    import torch

    apply_thread_policy(cpus)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    from visirl_compute.threads import release

    t0 = time.monotonic()
    try:
        if log is None:
            return fn(), time.monotonic() - t0
        with open(log, "a", buffering=1) as f:
            lines = LogLines(f)
            out, err = (_Tee(sys.stdout, lines), _Tee(sys.stderr, lines)) if tee else (lines, lines)
            try:
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    return fn(), time.monotonic() - t0
            finally:
                lines.close()
    finally:
        release()  # an idle worker holds no share of the cores


def run_graph(tasks: list[GraphTask], cfg: PoolConfig | None = None, on_start: Callable[[str], None] | None = None,
              on_done: Callable[[str, float], None] | None = None, progress: bool = True, desc: str = "stages") -> dict:
    """Run the tasks (listed in a valid order, which is also their priority) and return name -> result.
    Local (PoolConfig.local): one after the other in list order, in this process, each with its thread budget.
    Otherwise on Ray, as many at once as the cores allow (cores: PoolConfig.workers, or the machine's / the
    cluster's). One progress line for all: tasks done, and those running with their time so far.
    `on_start(name)` and `on_done(name, seconds)` run in this process. A task whose worker died runs again
    (PoolConfig.retries)."""
    from tqdm import tqdm

    cfg = cfg or PoolConfig()
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise ValueError("run_graph: task names must be unique")
    known = set()
    for t in tasks:
        missing = [d for d in t.deps if d not in known]
        if missing:
            raise ValueError(f"run_graph: {t.name} depends on {', '.join(missing)}, not listed before it")
        known.add(t.name)
    results: dict = {}
    # Not on a terminal (a log file) the bar is written when a task ends, not every second.
    bar = tqdm(total=len(tasks), desc=desc, unit="stage", disable=not progress, file=sys.stderr,
               mininterval=0.1 if sys.stderr.isatty() else 3600.0)
    try:
        if cfg.local:
            for t in tasks:
                bar.set_postfix_str(t.name)
                if on_start:
                    on_start(t.name)
                results[t.name], dt = _run_task(t.fn, t.cpus, t.log, t.seed, tee=True)
                if on_done:
                    on_done(t.name, dt)
                bar.update(1)
            return results
        with ray_session(cfg.address, max(machine_cores(), cfg.workers)) as ray:
            _graph_ray(ray, tasks, cfg, results, bar, on_start, on_done)
        return results
    finally:
        bar.close()


def _last_line(exc: BaseException) -> str:
    """The last non-empty line of an exception's text (a worker's traceback ends with the error itself)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


def _cause(exc) -> BaseException:
    """The exception a task raised on its worker (RayTaskError wraps it)."""
    cause = getattr(exc, "cause", None)
    return cause if isinstance(cause, BaseException) else exc.as_instanceof_cause()


def _named(cause: BaseException, what: str, log: str | None) -> BaseException:
    """The task's exception, of its own type where it can be rebuilt from a message, naming the task."""
    msg = f"{what}: {cause}" + (f" (log: {log})" if log else "")
    try:
        return type(cause)(msg)
    except Exception:
        return RuntimeError(msg)


def startable(waiting: list[GraphTask], done, cores: int, used: int, running: bool) -> list[GraphTask]:
    """The tasks of `waiting` to start now, given `done` (the finished tasks' names) and `used` of `cores`
    busy: those whose deps are done, the ones that need the most cores first and otherwise in list order
    (their priority), each while it fits (a task that needs more cores than there are runs alone). Multi-core
    tasks first: listed after one-core tasks that keep becoming ready (evaluations), they would otherwise wait
    for a moment when every core is free, which a stream of one-core tasks rarely leaves."""
    chosen = []
    for t in sorted(waiting, key=lambda t: -min(t.cpus, cores)):  # stable: list order among equals
        need = min(t.cpus, cores)
        if not all(d in done for d in t.deps) or (used + need > cores and (running or chosen)):
            continue
        chosen.append(t)
        used += need
    return chosen


def _graph_ray(ray, tasks, cfg, results, bar, on_start, on_done) -> None:
    from ray.exceptions import RayTaskError, WorkerCrashedError, RayActorError

    cores = cfg.workers or int(ray.cluster_resources().get("CPU", machine_cores()))
    live = sys.stderr.isatty()
    remote = ray.remote(max_retries=0)(_run_task)
    waiting = list(tasks)
    running: dict = {}  # ref -> (task, started)
    deaths: dict[str, int] = {}
    used = 0
    while waiting or running:
        for t in startable(waiting, results, cores, used, bool(running)):
            need = min(t.cpus, cores)
            waiting.remove(t)
            used += need
            if on_start:
                on_start(t.name)
            running[remote.options(num_cpus=need).remote(t.fn, t.cpus, t.log, t.seed)] = (t, time.monotonic(), need)
        if not running:
            raise RuntimeError("run_graph: tasks wait on dependencies that never run: "
                               + ", ".join(t.name for t in waiting))
        done, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
        if live:  # on a terminal: the running stages and their time so far, refreshed each second
            now = time.monotonic()
            bar.set_postfix_str(", ".join(f"{t.name} {now - t0:.0f}s" for t, t0, _ in running.values()),
                                refresh=True)
        if not done:
            continue
        t, _t0, need = running.pop(done[0])
        used -= need
        try:
            results[t.name], dt = ray.get(done[0])
        except RayTaskError as exc:
            raise _named(_cause(exc), f"stage {t.name}", t.log) from None
        except (WorkerCrashedError, RayActorError):
            deaths[t.name] = deaths.get(t.name, 0) + 1
            if deaths[t.name] > cfg.retries:
                raise WorkerDied(f"stage {t.name}: its worker died {deaths[t.name]} times") from None
            print(f"stage {t.name}: its worker died; running it again", file=sys.stderr)
            waiting.insert(0, t)
            continue
        if on_done:
            on_done(t.name, dt)
        bar.update(1)
