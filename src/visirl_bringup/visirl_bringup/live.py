"""`./visirl launch`: the trained system live on the ROS graph, from a YAML launch file.

The default launch file (src/visirl_bringup/launch/live.launch.yaml) starts sim_node in real time (30 Hz, a new
scene after each episode), keypoint_node and mpc_node with a pipeline run's trained models and best policy, and
optionally a recorder. What the nodes need beyond the models (the goal from the demonstrations, the policy's MPC
settings) is written once into RUN/live/ (`prepare_live`, also a pipeline stage): a goal file and a ROS 2
parameters file, so that the launch file only names them. The simulator renders the camera the detector was
trained for (sim_node's camera_from), so image size and views always agree.

While the graph runs this process prints each process and its topics once they are up, and one line per
episode (success, steps, running success rate) from /visirl/episode.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

LIVE_POLICY = "irl:task_frame"


def default_launch_file() -> Path:
    """The installed live.launch.yaml (the source tree's when the package is not installed)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("visirl_bringup")) / "launch" / "live.launch.yaml"
        if path.is_file():
            return path
    except Exception:  # noqa: BLE001  (not installed: fall back to the source tree)
        pass
    return Path(__file__).resolve().parents[1] / "launch" / "live.launch.yaml"


def prepare_live(run: Path, policy: str = LIVE_POLICY, log=print) -> Path:
    """RUN/live/ for `policy` with the pipeline's MPC settings for it (visirl_bringup.live_files.write_live_files)."""
    from visirl_bringup.live_files import write_live_files
    from visirl_bringup.pipeline import PipelineConfig

    return write_live_files(run, policy, PipelineConfig().mpc_for(policy), log=log)


HIDDEN_TOPICS = ("/rosout", "/parameter_events")
"""Topics every node has: left out of the printed graph."""


class LiveMonitor:
    """The launcher's eyes on the graph: prints the processes' topics once their nodes are up, and one line per
    finished episode. Spins a private node of its own; `tick()` is the launcher's run-loop callback."""

    def __init__(self, node_names: list[str], out=sys.stdout, discovery_timeout: float = 30.0):
        from visirl_msgs.msg import EpisodeStatus
        from visirl_ros.node import private_node

        self.out = out
        self._ctx = private_node(f"_visirl_launch_{os.getpid()}", enable_rosout=False,
                                 start_parameter_services=False)
        self.node, self.executor = self._ctx.__enter__()
        self.node_names = list(node_names)
        self.t0 = time.monotonic()
        self.discovery_timeout = discovery_timeout
        self.graph_printed = False
        self._printed: dict[str, tuple[str, str]] = {}  # node -> the endpoints last printed
        self._printed_at = 0.0
        self.results: list[tuple[int, int, bool, int, str]] = []  # (episode, seed, success, steps, reason)
        self.current: tuple[int, float] | None = None  # (episode, start time)
        self._done_episodes: set[int] = set()
        self.node.create_subscription(EpisodeStatus, "/visirl/episode", self.on_status, 50)

    def say(self, text: str) -> None:
        print(f"[launch] {text}", file=self.out, flush=True)

    def on_status(self, msg) -> None:
        if self.current is None or self.current[0] != msg.episode:
            self.current = (int(msg.episode), time.monotonic())
        if msg.done and msg.episode not in self._done_episodes:
            self._done_episodes.add(int(msg.episode))
            self.results.append((int(msg.episode), int(msg.seed), bool(msg.success), int(msg.step), msg.reason))
            n, ok = len(self.results), sum(r[2] for r in self.results)
            secs = time.monotonic() - self.current[1]
            what = "success" if msg.success else f"failure ({msg.reason or 'ended'})"
            self.say(f"episode {msg.episode} (seed {msg.seed}): {what} after {msg.step} steps, {secs:.1f} s; "
                     f"{ok}/{n} placed so far ({100 * ok / n:.0f} %)")

    def _endpoints(self, name: str, names: dict) -> tuple[str, str] | None:
        """A node's own publishers and subscriptions, formatted (None while it is not on the graph)."""
        base = name.rsplit("/", 1)[-1]
        if base not in names:
            return None
        fmt = lambda items: ", ".join(f"{t}" for t, _ty in sorted(items) if t not in HIDDEN_TOPICS) or "-"  # noqa: E731
        return (fmt(self.node.get_publisher_names_and_types_by_node(base, names[base])),
                fmt(self.node.get_subscriber_names_and_types_by_node(base, names[base])))

    def print_graph(self, only: list[str] | None = None) -> None:
        names = dict((n, ns) for n, ns in self.node.get_node_names_and_namespaces())
        for name in only or self.node_names:
            ends = self._endpoints(name, names)
            if ends is None:
                self.say(f"{name}: not on the graph (yet)")
                continue
            self._printed[name] = ends
            self.say(f"{name}: publishes {ends[0]}")
            self.say(f"{' ' * len(name)}  subscribes {ends[1]}")

    def _reprint_changes(self) -> None:
        """For discovery_timeout after the graph was printed: a node whose endpoints changed since (it creates them
        one by one while it loads its models) is printed again."""
        if time.monotonic() - self._printed_at > self.discovery_timeout:
            return
        names = dict((n, ns) for n, ns in self.node.get_node_names_and_namespaces())
        changed = [n for n in self.node_names
                   if (e := self._endpoints(n, names)) is not None and e != self._printed.get(n)]
        if changed:
            self.print_graph(changed)

    def tick(self, launcher) -> None:
        self.executor.spin_once(timeout_sec=0.05)
        if self.graph_printed:
            self._reprint_changes()
        else:
            up = dict(self.node.get_node_names_and_namespaces())
            # ready: on the graph, and some of its own topics discovered (not only /rosout)
            ends = [self._endpoints(n, up) for n in self.node_names]
            ready = all(e is not None and e != ("-", "-") for e in ends)
            if ready or time.monotonic() - self.t0 > self.discovery_timeout:
                time.sleep(0.3)
                self.executor.spin_once(timeout_sec=0.2)
                self.print_graph()
                self.graph_printed = True
                self._printed_at = time.monotonic()

    def close(self) -> None:
        n, ok = len(self.results), sum(r[2] for r in self.results)
        if n:
            self.say(f"{ok}/{n} episodes placed the cube ({100 * ok / n:.0f} %)")
        self._ctx.__exit__(None, None, None)


def _live_overrides(overrides: dict, prepare: bool) -> None:
    """The default launch file's RUN/live/ for the policy asked (policy:=, default LIVE_POLICY): (re)written when
    missing, asked for (--prepare) or written for another policy; and
    depth:=true where that policy decides from 3D keypoints (ValueError if depth:=false was given)."""
    from visirl_bringup.live_files import read_live_meta

    run = Path(overrides.get("run") or "runs/pipeline")
    meta = read_live_meta(run)
    policy = overrides.get("policy") or LIVE_POLICY
    if prepare or not (run / "live" / "params.yaml").is_file() or meta.get("policy", LIVE_POLICY) != policy:
        prepare_live(run, policy, log=lambda t: print(f"[launch] {t}", file=sys.stderr))
        meta = read_live_meta(run)
    if meta.get("depth"):
        if overrides.get("depth", "true").lower() != "true":
            raise ValueError(f"{policy} decides from 3D keypoints: it needs the RGB-D camera (leave out depth:=false)")
        overrides["depth"] = "true"
    overrides["policy"] = policy


def add_parser(verbs) -> None:
    p = verbs.add_parser(
        "launch", help="start a graph from a ROS 2 YAML launch file (default: the trained system live)",
        description="Start the processes of a ROS 2 YAML launch file (launch: / - arg / - node: {pkg, exec, name, "
                    "namespace, param, remap, respawn} / - executable), print each one's output with its name, "
                    "restart those with respawn: true, and stop them all on Ctrl-C / SIGTERM. The default file "
                    "runs the pipeline's trained policy live: sim_node in real time (a new scene after each "
                    "episode), keypoint_node, mpc_node, and with --record a bag recorder. Arguments of the file "
                    "as NAME:=VALUE (e.g. run:=runs/pipeline seed:=100 policy:=irl:points_frame_weighted).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", nargs="?", type=Path, default=None,
                   help="launch file (default: src/visirl_bringup/launch/live.launch.yaml)")
    p.add_argument("launch_args", nargs="*", metavar="NAME:=VALUE", help="launch arguments")
    p.add_argument("--record", type=Path, default=None, metavar="DIR",
                   help="record every topic but the images' overlay to bag DIR (the file's `record` argument)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--prepare", action="store_true",
                   help="(re)write RUN/live/ (goal and parameters) from RUN's models before starting")
    p.add_argument("--show-args", action="store_true", help="print the file's arguments and exit")
    p.set_defaults(func=cmd_launch)


def cmd_launch(args) -> int:
    from visirl_ros2cli.launch_file import LaunchFileError, load_launch_file
    from visirl_ros2cli.launcher import Launcher

    file = args.file
    extra = list(args.launch_args)
    if file is not None and ":=" in str(file):  # only arguments given: the default file
        extra.insert(0, str(file))
        file = None
    file = file or default_launch_file()
    overrides = {}
    for a in extra:
        name, sep, value = a.partition(":=")
        if not sep or not name:
            print(f"error: launch argument {a!r}: give NAME:=VALUE", file=sys.stderr)
            return 2
        overrides[name] = value
    if args.record is not None:
        if args.record.exists():
            print(f"error: --record {args.record}: exists (give a new folder)", file=sys.stderr)
            return 2
        overrides["record"] = str(args.record)
        overrides["recording"] = "true"
    try:
        if args.show_args:
            desc = load_launch_file(file, {}, args_only=True)
            for a in desc.args:
                print(f"{a.name} (default {a.default!r}): {a.description}")
            return 0
        if file == default_launch_file():
            _live_overrides(overrides, args.prepare)
        desc = load_launch_file(file, overrides)
    except (LaunchFileError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"[launch] {file}: {len(desc.processes)} process(es): {', '.join(p.name for p in desc.processes)}; "
          f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}; Ctrl-C stops them all", flush=True)
    monitor = LiveMonitor([p.name for p in desc.processes if p.is_node])
    launcher = Launcher(desc, os.environ, on_tick=monitor.tick)
    try:
        return launcher.run(duration=args.duration)
    finally:
        monitor.close()
