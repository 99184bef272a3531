"""Record episodes of the live graph as rosbag2 bags: `./visirl demos` and `./visirl collect`.

Starts sim_node (lockstep, so the expert in another process is in the loop at full speed) and
expert_node as their own processes, records their topics at 30 Hz into one bag per episode
(`<out>/<prefix>_<NNN>/`), resets the simulator through /sim/reset for each episode, and writes
`<out>/episodes.yaml` (seed, steps, success, reason, bag of each episode) when it is done.

demos:   the noise-free expert; only successful episodes count (a failed seed is logged and skipped).
collect: the noisy expert (correlated target noise, perturbed waypoints, joint noise, random excursions,
         noise scale drawn per episode) for keypoint and dynamics training; every episode is kept.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

#: Topics in every episode bag.
TOPICS = {
    "/camera/image_raw": "sensor_msgs/msg/Image",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/joint_commands": "std_msgs/msg/Float64MultiArray",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/visirl/episode": "visirl_msgs/msg/EpisodeStatus",
    "/visirl/privileged": "visirl_msgs/msg/PrivilegedState",
    "/visirl/expert_phase": "std_msgs/msg/String",
}
#: Recorded as well where the simulator renders them (SimConfig.render_depth): the RGB-D camera's depth image
#: and, to lift its pixels into the base frame offline, the camera's pose on /tf_static.
OPTIONAL_TOPICS = {"/camera/depth/image_raw": "sensor_msgs/msg/Image", "/tf_static": "tf2_msgs/msg/TFMessage"}
#: Latched topics (transient local, published once): written at the start of every episode bag.
LATCHED_TOPICS = ("/camera/camera_info", "/tf_static")
#: Topics with one message per control step in a recorded bag (with the expert's phase; commands one fewer).
PER_STEP_TOPICS = ("/camera/image_raw", "/joint_states", "/clock", "/visirl/episode", "/visirl/privileged")
#: Optional topics with one message per control step.
PER_STEP_OPTIONAL = ("/camera/depth/image_raw",)

#: Expert settings for exploration data (`collect`).
COLLECT_EXPERT = {
    "target_noise_std": 0.015, "waypoint_noise_std": 0.01, "joint_noise_std": 0.01,
    "excursion_prob": 0.5, "randomize_noise": True, "joint_offset_std": 0.15,
}


@dataclass
class EpisodeRecord:
    index: int
    seed: int
    steps: int
    success: bool
    reason: str
    bag: str
    seconds: float


class Recorder:
    """The recording node: raw KEEP_ALL subscriptions into the bag of the current episode."""

    def __init__(self, node, storage: str, depth: bool = False):
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, DurabilityPolicy

        from visirl_msgs.srv import ResetEpisode
        from visirl_ros.msgtypes import get_message_class

        self.node, self.storage = node, storage
        self.bag = None
        self.last_rx = time.monotonic()
        self.phase = ""
        self.status = None
        self.latched: dict[str, bytes] = {}  # the latched topics' messages, once they arrived
        self.reset_client = node.create_client(ResetEpisode, "/sim/reset")
        self.subscriptions = {}
        self.topics = {**TOPICS, **(OPTIONAL_TOPICS if depth else {})}
        for topic, type_name in self.topics.items():
            latched = topic in LATCHED_TOPICS
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            self.subscriptions[topic] = node.create_subscription(
                get_message_class(type_name), topic, lambda data, info, t=topic: self.on_raw(t, data, info), qos,
                raw=True)
        self._matched_at: float | None = None

    def matched(self, topics=None, settle: float = 0.3) -> bool:
        """True once every subscription (of `topics`, default all) has matched a publisher on our side, and
        `settle` s have passed since: the publisher's side matches us a moment later, and a volatile sample
        sent before that would never reach the bag."""
        subs = [self.subscriptions[t] for t in (topics or self.subscriptions)]
        if not all(s.get_publisher_count() > 0 for s in subs):
            self._matched_at = None
            return False
        if self._matched_at is None:
            self._matched_at = time.monotonic()
        return time.monotonic() - self._matched_at >= settle

    def count(self, topic: str) -> int:
        """Messages of `topic` in the open bag."""
        return 0 if self.bag is None else int(self.bag.counts.get(topic, 0))

    def on_raw(self, topic: str, data: bytes, info) -> None:
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String

        from visirl_msgs.msg import EpisodeStatus

        self.last_rx = time.monotonic()
        if topic in LATCHED_TOPICS:
            self.latched[topic] = data
        elif topic == "/visirl/expert_phase":
            self.phase = deserialize_message(data, String).data
        elif topic == "/visirl/episode":
            self.status = deserialize_message(data, EpisodeStatus)
        if self.bag is not None:
            self.bag.write(topic, info["received_timestamp"], data)

    def open(self, path: Path) -> None:
        from visirl_ros.bag import BagWriter, make_qos

        self.bag = BagWriter(path, self.storage)
        for topic, type_name in self.topics.items():
            self.bag.add_topic(topic, type_name, [make_qos(True, topic in LATCHED_TOPICS, 100)])
        for topic, data in self.latched.items():  # latched: written once at the start of every episode bag
            self.bag.write(topic, time.time_ns(), data)

    def close(self) -> dict[str, int]:
        counts = dict(self.bag.counts)
        self.bag.close()
        self.bag = None
        return counts


class RecordSession:
    """sim_node (lockstep) and expert_node as processes in a ROS domain of their own, and a recorder node
    in this process: `episode(path, seed)` records one episode into the bag `path`. A context manager."""

    def __init__(self, image_size: int, kind: str, storage: str = "mcap", expert_params: dict | None = None,
                 sim: dict | None = None):
        import contextlib

        self.image_size, self.kind, self.storage = image_size, kind, storage
        self.expert_params, self.sim = expert_params or {}, dict(sim or {})
        self.max_steps = 480
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> "RecordSession":
        from visirl_ros.processes import check_alive, executable, launched
        from visirl_ros.ros_args import ros_args
        from visirl_ros.ros_env import claimed_domain
        from visirl_ros.node import private_node, spin_until

        # A domain of our own: a live graph in the user's domain, another worker or a test cannot mix in.
        domain = self._stack.enter_context(claimed_domain())
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        sim_params = {"mode": "lockstep", "lockstep_timeout": 0.0, "lockstep_wait_subscribers": 2,  # expert + us
                      "seed": 0, "image_size": self.image_size, "max_steps": self.max_steps, **self.sim}
        commands = [[executable("visirl_sim", "sim_node"), *ros_args(sim_params)],
                    [executable("visirl_sim", "expert_node"), *ros_args(self.expert_params)]]
        try:
            self.procs = self._stack.enter_context(launched(commands, env))
            self.node, self.ex = self._stack.enter_context(private_node(f"_visirl_recorder_{os.getpid()}", domain))
            rec = self.rec = Recorder(self.node, self.storage, depth=bool(self.sim.get("render_depth")))
            self._stack.callback(lambda: rec.bag is not None and rec.close())
            node, procs = self.node, self.procs
            if not spin_until(self.ex, lambda: check_alive(procs) and rec.reset_client.service_is_ready()
                              and node.count_publishers("/joint_commands") > 0
                              and all(node.count_subscribers(t) >= 2 for t in
                                      ("/visirl/episode", "/joint_states", "/visirl/privileged"))
                              and rec.matched([t for t in rec.topics if t != "/clock"])
                              and all(t in rec.latched for t in LATCHED_TOPICS if t in rec.topics),
                              60.0):  # latched: every bag starts with them
                raise RuntimeError("sim_node / expert_node did not come up within 60 s")
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._stack.close()

    def episode(self, path: Path, seed: int, attempts: int = 3) -> EpisodeRecord:
        """Record the episode of `seed` into the bag `path`; its record (index -1: the caller numbers them).
        A bag that is still missing messages when the episode is over is recorded again (the same episode:
        the scene and the expert's noise come from the seed); after `attempts` such bags, RuntimeError."""
        t0 = time.monotonic()
        for attempt in range(1, attempts + 1):
            st, counts, short = self._record_once(Path(path), seed)
            if not short:
                self.last_counts = counts
                return EpisodeRecord(-1, int(seed), int(st.step), bool(st.success), st.reason, Path(path).name,
                                     round(time.monotonic() - t0, 3))
            print(f"recording seed {seed}: the bag is missing messages of {short} (attempt {attempt} of "
                  f"{attempts}); recording the episode again", file=sys.stderr)
        raise RuntimeError(f"recording seed {seed}: {attempts} bags in a row were missing messages ({short})")

    def _record_once(self, path: Path, seed: int):
        from visirl_msgs.srv import ResetEpisode
        from visirl_ros.processes import check_alive
        from visirl_ros.node import spin_until

        rec, ex, procs, max_steps = self.rec, self.ex, self.procs, self.max_steps
        shutil.rmtree(path, ignore_errors=True)  # what a worker that died, or a short attempt, left of it
        rec.open(path)
        rec.phase, rec.status = "", None
        future = rec.reset_client.call_async(ResetEpisode.Request(seed=int(seed)))
        if not spin_until(ex, future.done, 30.0) or not future.result().success:
            raise RuntimeError(f"reset to seed {seed} failed")
        episode = future.result().episode

        def finished() -> bool:
            check_alive(procs)
            st = rec.status
            # The expert always reaches "done" (every phase has a timeout); the step cap is a safety net.
            return st is not None and st.episode == episode and (rec.phase == "done" or st.step >= max_steps + 300)

        if not spin_until(ex, finished, 120.0):
            raise RuntimeError(f"episode with seed {seed} did not finish within 120 s")
        short: dict[str, int] = {}
        if rec.phase == "done":
            # The expert published one phase per step, "done" last, in order on its topic: so the episode has
            # that many steps, and every per-step topic must reach that count. A topic can lag far behind the
            # others (a sample lost on loopback under load waits for its reliable repair, holding back the
            # ones after it): wait for the counts, not for a quiet moment.
            n = rec.count("/visirl/expert_phase")
            topics = [t for t in (*PER_STEP_TOPICS, *PER_STEP_OPTIONAL)
                      if t in rec.subscriptions and rec.subscriptions[t].get_publisher_count() > 0]

            def missing() -> dict[str, int]:
                want = {t: n for t in topics} | {"/joint_commands": n - 1}
                return {t: rec.count(t) for t, k in want.items() if rec.count(t) < k}

            spin_until(ex, lambda: not missing(), 30.0)
            short = missing()
        else:  # the step cap: drain what is still in flight, then complete the bag
            spin_until(ex, lambda: rec.count("/joint_commands") >= rec.status.step, 5.0)
        spin_until(ex, lambda: time.monotonic() - rec.last_rx > 0.15, 5.0)
        st = rec.status
        counts = rec.close()
        return st, counts, short


class RecordWorker:
    """A RecordSession as a worker of visirl_compute.workers.WorkerPool (its nodes start once)."""

    def __init__(self, *session_args):
        self.session = RecordSession(*session_args).__enter__()

    def episode(self, path: str, seed: int) -> EpisodeRecord:
        return self.session.episode(Path(path), seed)

    def close(self) -> None:
        self.session.__exit__(None, None, None)

    def __del__(self) -> None:  # a Ray actor is killed without close()
        try:
            self.close()
        except Exception:
            pass


def record_episodes(out: Path, count: int, seed: int, image_size: int, kind: str, storage: str = "mcap",
                    expert_params: dict | None = None, max_attempts: int | None = None,
                    progress: bool = True, sim: dict | None = None, pool=None) -> list[EpisodeRecord]:
    """Record `count` episodes (kind 'demo': successful ones only) into `out`; returns their records.
    sim: SimConfig fields for sim_node beyond the image size, e.g. {"camera_views": 2} for side-by-side
    images of two cameras; they are written to the index. pool: a visirl_compute.workers.PoolConfig to spread
    the episodes over workers (each with its own nodes and domain); default one, in this process.

    Episode k is the k-th seed from `seed` on (for demos: the k-th whose expert succeeds; failed seeds are
    logged and skipped); its bag is `<out>/<prefix>_<k:03d>`. Seeds go out in waves (as many as episodes are
    still missing), so any number of workers records the same seeds into the same bags."""
    from visirl_ros.bag import rename_bag
    from visirl_compute.workers import PoolConfig, WorkerPool

    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out}: exists and is not empty; choose a new output folder")
    out.mkdir(parents=True, exist_ok=True)
    staging = out / ".recording"  # bags named by seed until their episode number is known
    attempts = max_attempts or (count * 2 if kind == "demo" else count)
    prefix = "demo" if kind == "demo" else "explore"
    kept: list[EpisodeRecord] = []
    next_seed, tried = seed, 0
    desc = "recording demos" if kind == "demo" else "recording exploration"
    with WorkerPool(RecordWorker, (image_size, kind, storage, expert_params, sim), pool or PoolConfig(workers=1),
                    desc=desc, progress=progress) as workers:
        while len(kept) < count and tried < attempts:
            wave = list(range(next_seed, next_seed + min(count - len(kept), attempts - tried)))
            next_seed, tried = next_seed + len(wave), tried + len(wave)
            for r in workers.map("episode", [(str(staging / f"seed_{s}"), s) for s in wave]):
                if kind == "demo" and not r.success:
                    shutil.rmtree(staging / r.bag)
                    print(f"seed {r.seed}: expert failed ({r.reason}); skipped", file=sys.stderr)
                    continue
                name = f"{prefix}_{len(kept):03d}"
                rename_bag(staging / r.bag, out / name)
                r.index, r.bag = len(kept), name
                kept.append(r)
    shutil.rmtree(staging, ignore_errors=True)
    if len(kept) < count:
        raise RuntimeError(f"only {len(kept)} of {count} episodes succeeded in {attempts} attempts")
    index = {"kind": kind, "image_size": image_size, **({"sim": dict(sim)} if sim else {}), "storage": storage,
             "first_seed": seed, "expert": expert_params or {}, "control_hz": 30, "learning_hz": 5,
             "episodes": [vars(r) for r in kept]}
    write_episodes_index(out, index)
    return kept


def write_episodes_index(out: Path, index: dict) -> None:
    """`out/episodes.yaml` (what visirl_sim.dataset reads), via a temp file and a rename."""
    tmp = Path(out) / "episodes.yaml.tmp"
    tmp.write_text(yaml.safe_dump(index, sort_keys=False))
    os.replace(tmp, Path(out) / "episodes.yaml")


def typed_sim_fields(fields: dict, image_size: int) -> dict:
    """SimConfig fields given as FIELD=VALUE (or YAML) validated and with their fields' types (15 -> 15.0 for a
    float, tuples as lists), ready to be ROS parameters of sim_node; ValueError naming a bad field."""
    from visirl_sim.config import SimConfig

    if "image_size" in fields:
        raise ValueError("image_size is set on its own (--image-size), not among the SimConfig fields")
    checked = SimConfig.from_mapping({**fields, "image_size": image_size})
    return {k: list(v) if isinstance(v, tuple) else v for k, v in ((k, getattr(checked, k)) for k in fields)}


def typed_expert_fields(fields: dict) -> dict:
    """ExpertConfig fields validated and with their fields' types (0 -> 0.0 for a float), ready to be ROS
    parameters of expert_node; ValueError naming a bad field."""
    from visirl_compute.configs import from_mapping
    from visirl_sim.expert import ExpertConfig

    checked = from_mapping(ExpertConfig, fields)
    return {k: getattr(checked, k) for k in fields}


def recorded_cameras(folders) -> dict:
    """The camera settings (camera_* SimConfig fields that differ from the defaults) the episodes of `folders`
    were recorded with, from their episodes.yaml; {} for the default camera. ValueError if they differ."""
    import json

    seen = {}
    for d in folders:
        index = Path(d) / "episodes.yaml"
        sim = (yaml.safe_load(index.read_text()) or {}).get("sim", {}) if index.exists() else {}
        seen[str(d)] = {k: v for k, v in sim.items() if k.startswith("camera")}
    if len({json.dumps(v, sort_keys=True) for v in seen.values()}) > 1:
        raise ValueError("the data folders were recorded with different cameras: "
                         + "; ".join(f"{d}: {v or 'defaults'}" for d, v in seen.items()))
    return next(iter(seen.values()), {})


def _add_common(p: argparse.ArgumentParser, default_seed: int) -> None:
    p.add_argument("--out", required=True, type=Path, help="output folder (new or empty)")
    p.add_argument("--seed", type=int, default=default_seed, help="seed of the first episode (default %(default)s)")
    p.add_argument("--image-size", type=int, default=64, help="camera image size in px (default %(default)s)")
    p.add_argument("--camera-views", type=int, choices=(1, 2), default=1,
                   help="1 camera, or 2 side by side (SimConfig.camera_views; default %(default)s)")
    p.add_argument("--sim", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="override other SimConfig fields of sim_node, e.g. camera_fov_deg=15 "
                        "camera_eye=[2.4,2.3,2.0] (written to episodes.yaml, where readers of the data find them)")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap", help="bag storage (default mcap)")
    from visirl_compute.workers import add_pool_flags

    add_pool_flags(p)


def add_parsers(verbs) -> None:
    p = verbs.add_parser("demos", help="record expert demonstrations as bags (sim + expert nodes)",
                         description="Record successful demonstrations of the scripted expert as rosbag2 bags, "
                                     "one per episode, at 30 Hz (downsampled to 5 Hz when loaded).")
    p.add_argument("--n", type=int, default=20, help="number of demonstrations (default %(default)s)")
    _add_common(p, 0)
    p.set_defaults(func=_cmd_demos)
    p = verbs.add_parser("collect", help="record exploration data (noisy expert, random motions) as bags",
                         description="Record exploration episodes of the noisy expert (target, waypoint and joint "
                                     "noise, random excursions) for keypoint and dynamics training.")
    p.add_argument("--episodes", type=int, default=100, help="number of episodes (default %(default)s)")
    p.add_argument("--expert", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="override ExpertConfig fields of the exploration expert (defaults: "
                        + ", ".join(f"{k}={v}" for k, v in COLLECT_EXPERT.items()) + ")")
    p.add_argument("--big-cube-jitter", type=float, default=0.0, metavar="M",
                   help="move the target cube by up to M metres in x and y per episode, so that a keypoint detector "
                        "trained on these episodes sees it move (SimConfig.big_cube_jitter; default 0)")
    _add_common(p, 1000)
    p.set_defaults(func=_cmd_collect)


def _run(args, kind: str, count: int, expert: dict) -> int:
    from visirl_ros.bag import BagError

    if count < 1:
        print("error: the number of episodes must be >= 1", file=sys.stderr)
        return 1
    t0 = time.monotonic()
    try:
        from visirl_compute.configs import parse_assignments

        sim = parse_assignments(args.sim, "--sim")
        if args.camera_views != 1:
            sim["camera_views"] = args.camera_views
        if getattr(args, "big_cube_jitter", 0.0):
            sim["big_cube_jitter"] = args.big_cube_jitter
        sim = typed_sim_fields(sim, args.image_size)  # validated before any node starts
        from visirl_compute.workers import pool_from_args

        records = record_episodes(args.out, count, args.seed, args.image_size, kind, args.storage, expert, sim=sim,
                                  pool=pool_from_args(args))
    except (FileExistsError, RuntimeError, BagError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    dt = time.monotonic() - t0
    ok = sum(r.success for r in records)
    steps = sum(r.steps for r in records)
    label = "demonstrations" if kind == "demo" else "exploration episodes"
    print(f"{label}: {len(records)} episodes ({ok} successful, {steps} steps at 30 Hz) in {dt:.1f} s "
          f"({60 * len(records) / dt:.1f} episodes/min) -> {args.out}")
    return 0


def _cmd_demos(args) -> int:
    return _run(args, "demo", args.n, {})


def _cmd_collect(args) -> int:
    from visirl_compute.configs import parse_assignments

    try:
        expert = typed_expert_fields({**COLLECT_EXPERT, "seed": args.seed,
                                      **parse_assignments(args.expert, "--expert")})
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return _run(args, "explore", args.episodes, expert)
