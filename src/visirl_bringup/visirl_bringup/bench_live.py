"""`./visirl bench live` and `./visirl bench soak`: the live graph (live.launch.yaml, a pipeline run's models),
measured from outside while it runs episode after episode.

Per minute: episodes and successes, end-to-end latency (camera image -> command: the wall time from an image's
arrival at this process to the arrival of the /mpc/plan that names the image's stamp, so both legs go through
the same DDS transport; `decision` rows are the 5 Hz planned commands, `all` includes the ramp commands in
between), the planner's own time per decision, messages lost on reliable topics (the simulator stamps step k at
k / 30 s, so a gap in the stamps of /joint_states or /visirl/episode received here is a lost message: counted at
both ends), and the resident memory of each process. bench soak adds memory growth after the first minute.
With --faults, keypoint_node and then mpc_node are killed (SIGKILL) in the middle of an episode: the time until
the arm holds and until the respawned node plans again is printed, and the success rate before and after.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np


def _rss_mb(pid: int | None) -> float | None:
    """Resident memory (MiB) of a launched process; None while it is not running."""
    from visirl_compute.memory import current_rss_mb

    mb = None if pid is None else current_rss_mb(pid)
    return None if mb is None or mb != mb else mb


def _pct(values, q) -> float | None:
    return None if not values else round(float(np.percentile(values, q)), 1)


def add_parsers(bench_verbs) -> None:
    for name, minutes, mode, what in (
            ("live", 2.0, "realtime", "latency and success of the live graph in real time"),
            ("soak", 10.0, "fast", "the live graph for a long run: memory, lost messages, latency per minute")):
        p = bench_verbs.add_parser(name, help=what, description=__doc__.split("\n\n")[0] + f" This verb: {what}.")
        p.add_argument("--run", type=Path, default=Path("runs/pipeline"), help="pipeline run (default %(default)s)")
        p.add_argument("--minutes", type=float, default=minutes, help="how long (default %(default)s)")
        p.add_argument("--mode", choices=["realtime", "fast"], default=mode, help="sim_node mode (default %(default)s)")
        p.add_argument("--seed", type=int, default=27000, help="first scene (default %(default)s; held out)")
        p.add_argument("--faults", action="store_true",
                       help="kill keypoint_node, then mpc_node, mid-episode (SIGKILL) and measure the recovery")
        p.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
        p.set_defaults(func=cmd_bench_live, soak=name == "soak")


def _cdr_stamp_ns(data: bytes) -> int:
    """The header stamp of a CDR-serialised message whose first field is a std_msgs/Header (4 bytes of
    encapsulation, then int32 sec, uint32 nanosec): no deserialisation of the image itself."""
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nsec


class Watch:
    """The bench's node: what arrives, stamped with each message's *publish* time (DDS source timestamp, the
    publisher's system clock), so this process's own delays do not enter the figures. Raw subscriptions: the
    images are never deserialised here."""

    def __init__(self, node):
        from sensor_msgs.msg import Image, JointState
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rclpy.serialization import deserialize_message

        from visirl_msgs.msg import EpisodeStatus, PlanStatus

        self.img_pub: dict[int, int] = {}  # image stamp -> publish time (ns)
        self.lat: list[tuple[int, str, float, float]] = []  # (publish ns, mode, latency ms, plan ms)
        self.js_stamps: list[int] = []
        self.ep_stamps: list[int] = []
        self.speed: list[tuple[int, float]] = []  # (publish ns, max |arm joint velocity|)
        self.episodes: list[tuple[int, int, bool, int, int]] = []  # (publish ns, episode, success, steps, seed)
        self.episode_now: int | None = None
        self.step_now = 0
        self._done: set[int] = set()
        self._plan_cls, self._js_cls, self._ep_cls = PlanStatus, JointState, EpisodeStatus
        self._de = deserialize_message
        rel = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(Image, "/camera/image_raw", self.on_image, qos_profile_sensor_data, raw=True)
        node.create_subscription(PlanStatus, "/mpc/plan", self.on_plan, rel, raw=True)
        node.create_subscription(JointState, "/joint_states", self.on_joints, rel, raw=True)
        node.create_subscription(EpisodeStatus, "/visirl/episode", self.on_episode, rel, raw=True)

    def on_image(self, data, info) -> None:
        self.img_pub[_cdr_stamp_ns(data)] = info["source_timestamp"]
        if len(self.img_pub) > 5000:
            for k in sorted(self.img_pub)[:1000]:
                del self.img_pub[k]

    def on_plan(self, data, info) -> None:
        msg = self._de(data, self._plan_cls)
        sent = self.img_pub.get(_cdr_stamp_ns(data))
        if sent is not None and msg.mode in ("plan", "ramp"):
            self.lat.append((info["source_timestamp"], msg.mode, (info["source_timestamp"] - sent) / 1e6, msg.plan_ms))

    def on_joints(self, data, info) -> None:
        msg = self._de(data, self._js_cls)
        self.js_stamps.append(_cdr_stamp_ns(data))
        v = float(np.max(np.abs(msg.velocity[:7]))) if len(msg.velocity) >= 7 else 0.0
        self.speed.append((info["source_timestamp"], v))
        if len(self.speed) > 20000:
            del self.speed[:5000]

    def on_episode(self, data, info) -> None:
        msg = self._de(data, self._ep_cls)
        self.ep_stamps.append(_cdr_stamp_ns(data))
        self.episode_now, self.step_now = int(msg.episode), int(msg.step)
        if msg.done and msg.episode not in self._done:
            self._done.add(int(msg.episode))
            self.episodes.append((info["source_timestamp"], int(msg.episode), bool(msg.success), int(msg.step),
                                  int(msg.seed)))


def _lost(stamps: list[int], dt_ns: int) -> tuple[int, int]:
    """(received, missing) of a stream stamped k * dt: gaps in the received stamps (duplicates ignored)."""
    if not stamps:
        return 0, 0
    s = np.unique(np.asarray(stamps, dtype=np.int64))
    expected = int((s[-1] - s[0]) // dt_ns) + 1
    return len(s), expected - len(s)


def held_after(speed, t_kill, still: float = 0.02, settle=0.3):
    """How long after `t_kill` the arm's joint speed went below `still` rad/s and stayed there for `settle`
    (None: not within the samples). `speed`: (time, max |arm joint velocity|) pairs; times, `t_kill`, `settle`
    and the result in one unit (the bench: ns of the publishers' clocks; the fault tests: monotonic s)."""
    after = [(t, v) for t, v in list(speed) if t >= t_kill]
    for i, (t, v) in enumerate(after):
        if v < still and all(w < still for s, w in after[i:] if s <= t + settle) and after[-1][0] >= t + settle:
            return t - t_kill
    return None


NODES = ("sim_node", "keypoint_node", "mpc_node")
"""The nodes whose resident memory each row shows."""

STEP_NS = 1_000_000_000 // 30
"""The simulator's stamp step (30 Hz): a gap in the stamps of a reliable topic is a lost message."""


def cmd_bench_live(args) -> int:
    from visirl_ros.node import private_node
    from visirl_ros2cli.launch_file import LaunchFileError

    try:
        desc = _launch_description(args)
    except (LaunchFileError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    bench = LiveBench(args, desc)
    with private_node(f"_visirl_bench_live_{os.getpid()}", enable_rosout=False) as (node, ex):
        if not bench.run(node, ex):
            return 1
    _note_fault_episodes(bench.faults, bench.watch.episodes)
    out = _totals(args, bench.watch, bench.rows, bench.faults)
    _print_totals(out, bench.faults, bench.watch.episodes)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


def _launch_description(args):
    """live.launch.yaml on the run's models (its live files written first where the pipeline has not)."""
    from visirl_ros2cli.launch_file import load_launch_file

    from visirl_bringup.live import default_launch_file, prepare_live

    if not (args.run / "live" / "params.yaml").is_file():
        prepare_live(args.run, log=lambda t: print(t, file=sys.stderr))
    return load_launch_file(default_launch_file(), {"run": str(args.run), "seed": str(args.seed), "mode": args.mode,
                                                    "foxglove": "false"})


class LiveBench:
    """One bench run: the launched graph, what the Watch saw, a row per minute, and the faults it caused."""

    def __init__(self, args, desc):
        import io

        from visirl_ros2cli.launcher import Launcher

        from visirl_bringup.live import LiveMonitor

        self.args = args
        self.log = io.StringIO()
        self.monitor = LiveMonitor([p.name for p in desc.processes if p.is_node], out=self.log)
        self.launcher = Launcher(desc, os.environ, out=self.log)
        self.watch: Watch | None = None
        self.rows: list[dict] = []
        self.faults: dict = {}  # node -> its kill's episode, episodes before it, held_s, plans_again_after_s
        self.fault_plan = ["keypoint_node", "mpc_node"] if args.faults else []
        self.fault_at: dict | None = None  # the kill being followed
        self.since: dict = {}  # where the current minute starts: its time, and its first message of each stream

    def run(self, node, ex) -> bool:
        """Start the graph and measure it for --minutes (until SIGINT / SIGTERM at the most); False when it made no
        decision within 120 s. The graph is stopped either way."""
        self.watch = Watch(node)
        stop = {"flag": False}
        old = {s: signal.signal(s, lambda *_: stop.update(flag=True)) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.monotonic()
        try:
            for r in self.launcher.running:
                self.launcher.start(r)
            # The bench's node spins in a thread of its own, so its queues never wait on this loop.
            threading.Thread(target=ex.spin, daemon=True).start()
            if not self._up(stop, t0):
                print("error: the live graph made no decision within 120 s:\n" + self.log.getvalue()[-3000:],
                      file=sys.stderr)
                return False
            start = time.monotonic()
            self._print_header(start - t0)
            self._measure(stop, start)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.launcher.stop()
            ex.shutdown(timeout_sec=1.0)
            self.monitor.close()
        return True

    def _tick(self) -> float:
        self.launcher._reap()
        self.monitor.tick(self.launcher)
        return time.monotonic()

    def _up(self, stop: dict, t0: float) -> bool:
        """Until the first decision is seen (120 s at the most)."""
        while not self.watch.lat and time.monotonic() - t0 < 120 and not stop["flag"]:
            self._tick()
        return bool(self.watch.lat)

    def _print_header(self, up_s: float) -> None:
        args = self.args
        print(f"bench {'soak' if args.soak else 'live'}: {args.mode} mode, {args.minutes:g} min from seed "
              f"{args.seed}, run {args.run}; the graph was up in {up_s:.1f} s", flush=True)
        if args.mode == "fast":
            print("fast mode: the simulator steps as fast as it can, faster than the policy decides (it plans in "
                  "wall time), so episodes are not expected to succeed; this stresses transport and memory. "
                  "Success and latency that mean something: bench live (real time).", flush=True)
        print("| min | episodes | placed | decision latency p50 / p95 ms | all commands p50 / p95 ms | "
              "plan ms p50 / p95 | lost /joint_states | lost /visirl/episode | RSS MB (sim / kp / mpc) |")
        print("|---|---|---|---|---|---|---|---|---|")

    def _measure(self, stop: dict, start: float) -> None:
        """The faults as planned, and a row at the end of each minute and of the run."""
        self.since = {"t": start, "lat": 0, "episodes": 0, "joint_states": 0, "episode_status": 0}
        end = 60 * self.args.minutes
        while not stop["flag"] and time.monotonic() - start < end:
            now = self._tick()
            self._kill_on_plan(now)
            self._note_held(now)
            self._note_plans_again()
            if now - self.since["t"] >= 60 or now - start >= end:
                self.rows.append(self._row())
                _print_row(self.rows[-1])
                self._next_minute(now)

    def _kill_on_plan(self, now: float) -> None:
        """Faults: kill a node at step ~60 of an episode (mid-approach), one per two episodes."""
        w = self.watch
        if not self.fault_plan or self.fault_at is not None or w.step_now not in range(60, 90):
            return
        if len(w.episodes) < (2 if self.fault_plan[0] == "keypoint_node" else 4):
            return
        name = self.fault_plan.pop(0)
        self.launcher.kill(name)
        self.fault_at = {"node": name, "t": now, "t_ns": time.time_ns(), "episode": w.episode_now,
                         "episodes_before": len(w.episodes)}

    def _note_held(self, now: float) -> None:
        """1.5 s after a kill: how long the arm took to hold still."""
        f = self.fault_at
        if f is not None and now - f["t"] > 1.5 and "held_s" not in f:
            held = held_after(self.watch.speed, f["t_ns"], settle=300_000_000)
            f["held_s"] = None if held is None else round(held / 1e9, 3)

    def _note_plans_again(self) -> None:
        """Once the arm held: the first plan 0.5 s or more after the kill (the respawned node's) ends the fault."""
        f = self.fault_at
        if f is None or "held_s" not in f:
            return
        after = f["t_ns"] + 500_000_000
        lat = self.watch.lat
        if next((t for t, m, _l, _p in reversed(lat[-50:]) if m == "plan" and t > after), None) is None:
            return
        plan_again = next(t for t, m, _l, _p in lat if m == "plan" and t > after)
        f["plans_again_after_s"] = round((plan_again - f["t_ns"]) / 1e9, 2)
        self.faults[f.pop("node")] = {k: v for k, v in f.items() if k not in ("t", "t_ns")}
        self.fault_at = None

    def _row(self) -> dict:
        """The minute's figures, from the messages since it started."""
        w, s = self.watch, self.since
        lat, eps = w.lat[s["lat"]:], w.episodes[s["episodes"]:]
        rss = [_rss_mb(self.launcher.pid(n)) for n in NODES]
        dec = [v for _t, m, v, _p in lat if m == "plan"]
        plan = [p for _t, m, _v, p in lat if m == "plan"]
        alls = [v for _t, _m, v, _p in lat]
        return {"minute": len(self.rows) + 1, "episodes": len(eps), "placed": sum(e[2] for e in eps),
                "decision_ms": [_pct(dec, 50), _pct(dec, 95)], "all_ms": [_pct(alls, 50), _pct(alls, 95)],
                "plan_ms": [_pct(plan, 50), _pct(plan, 95)],
                "joint_states": list(_lost(w.js_stamps[s["joint_states"]:], STEP_NS)),
                "episode_status": list(_lost(w.ep_stamps[s["episode_status"]:], STEP_NS)),
                "rss_mb": [None if v is None else round(v) for v in rss]}

    def _next_minute(self, now: float) -> None:
        """The next minute starts now; the stamp streams overlap by one message so that a loss at the boundary is
        counted."""
        w = self.watch
        self.since = {"t": now, "lat": len(w.lat), "episodes": len(w.episodes),
                      "joint_states": max(0, len(w.js_stamps) - 1), "episode_status": max(0, len(w.ep_stamps) - 1)}


def _print_row(row: dict) -> None:
    (rec_js, lost_js), (rec_ep, lost_ep) = row["joint_states"], row["episode_status"]
    print(f"| {row['minute']} | {row['episodes']} | {row['placed']} | {row['decision_ms'][0]} / "
          f"{row['decision_ms'][1]} | {row['all_ms'][0]} / {row['all_ms'][1]} | {row['plan_ms'][0]} / "
          f"{row['plan_ms'][1]} | {lost_js} of {rec_js + lost_js} | {lost_ep} of {rec_ep + lost_ep} | "
          f"{' / '.join('-' if v is None else str(v) for v in row['rss_mb'])} |", flush=True)


def _note_fault_episodes(faults: dict, eps: list) -> None:
    """Each fault's episode_placed: whether the episode of the kill was placed (None: it did not end)."""
    for f in faults.values():
        ended = next((e for e in eps if e[1] == f["episode"]), None)
        f["episode_placed"] = None if ended is None else ended[2]


def _totals(args, watch: Watch, rows: list[dict], faults: dict) -> dict:
    """The run's figures: its rows, the latencies over all of it, the messages lost, the faults, each episode."""
    dec = [v for _t, m, v, _p in watch.lat if m == "plan"]
    alls = [v for _t, _m, v, _p in watch.lat]
    eps = watch.episodes
    out = {"mode": args.mode, "minutes": args.minutes, "seed": args.seed, "run": str(args.run), "rows": rows,
           "episodes": len(eps), "placed": sum(e[2] for e in eps),
           "decision_latency_ms": {"p50": _pct(dec, 50), "p95": _pct(dec, 95), "n": len(dec)},
           "all_commands_latency_ms": {"p50": _pct(alls, 50), "p95": _pct(alls, 95), "n": len(alls)},
           "lost_joint_states": sum(r["joint_states"][1] for r in rows),
           "lost_episode_status": sum(r["episode_status"][1] for r in rows), "faults": faults,
           "episode_results": [{"episode": e[1], "seed": e[4], "success": e[2], "steps": e[3]} for e in eps]}
    if len(rows) >= 2:
        out["memory_growth_after_minute_1_pct"] = _memory_growth(rows, faults)
    return out


def _memory_growth(rows: list[dict], faults: dict) -> dict:
    """Each node's resident memory growth from the first minute to the last (%), killed nodes left out."""
    growth = {}
    for i, n in enumerate(NODES):
        a, b = rows[0]["rss_mb"][i], rows[-1]["rss_mb"][i]
        if a and b and n not in faults:
            growth[n] = round(100 * (b - a) / a, 1)
    return growth


def _print_totals(out: dict, faults: dict, eps: list) -> None:
    dec = out["decision_latency_ms"]
    print(f"episodes {out['episodes']}, placed {out['placed']}"
          + (f" ({100 * out['placed'] / out['episodes']:.0f} %)" if eps else "")
          + f"; decision latency p50 {dec['p50']} ms, p95 {dec['p95']} ms"
          f" ({dec['n']} decisions); all commands p50 {out['all_commands_latency_ms']['p50']} ms, p95 "
          f"{out['all_commands_latency_ms']['p95']} ms; lost on reliable topics: /joint_states "
          f"{out['lost_joint_states']}, /visirl/episode {out['lost_episode_status']}")
    if "memory_growth_after_minute_1_pct" in out:
        print(f"memory growth after minute 1: {json.dumps(out['memory_growth_after_minute_1_pct'])} %")
    for name, f in faults.items():
        outcome = {True: "was placed", False: "failed", None: "did not end"}[f["episode_placed"]]
        print(f"killed {name} (SIGKILL) in episode {f['episode']}: the arm held after {f['held_s']} s; the respawned "
              f"node planned again after {f.get('plans_again_after_s')} s; that episode {outcome}")
    if faults:
        first = min(f["episodes_before"] for f in faults.values())
        before, after = eps[:first], eps[first:]
        print(f"success before the first kill {sum(e[2] for e in before)}/{len(before)}, from it on "
              f"{sum(e[2] for e in after)}/{len(after)}")
