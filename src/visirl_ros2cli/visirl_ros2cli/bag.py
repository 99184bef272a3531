"""`./visirl bag record|info|play` — rosbag2 bags without rosbag2, on rclpy and the rosbags library."""

from __future__ import annotations

import contextlib
import datetime as dt
import re
import signal
import sys
import time
from pathlib import Path

from visirl_ros2cli.common import CliError, absolute_topic, run_guarded, tool_node


def add_parser(verbs) -> None:
    p = verbs.add_parser("bag", help="record, inspect and play rosbag2 bags (like ros2 bag)",
                         description="Record, inspect and play rosbag2 bags (metadata version 9, MCAP or "
                                     "SQLite 3), readable by the rosbags library and the mcap tools.")
    sub = p.add_subparsers(dest="bag_verb", required=True, metavar="<record|info|play|reindex>")

    q = sub.add_parser("record", help="record topics to a new bag",
                       description="Record topics to a new bag folder until Ctrl-C/SIGTERM (or --max-duration). "
                                   "On stop, every message received is written and metadata.yaml completed.")
    q.add_argument("topics", nargs="*", help="topics to record (waits for those not yet published)")
    q.add_argument("-a", "--all", action="store_true", help="record every topic, including ones that appear later")
    q.add_argument("-o", "--output", required=True, help="bag folder to create (must not exist)")
    q.add_argument("-s", "--storage", choices=["mcap", "sqlite3"], default="mcap", help="storage (default mcap)")
    q.add_argument("-x", "--exclude-regex", default=None, help="with -a: skip topics matching this regex")
    q.add_argument("--max-duration", type=float, default=0.0, help="stop after this many seconds")
    q.add_argument("--node-name", default=None, help="name of the recorder's node (default: a hidden one)")
    q.set_defaults(func=lambda a: run_guarded(cmd_record, a))

    q = sub.add_parser("info", help="summarise a bag", description="Print a bag's files, size, duration and topics.")
    q.add_argument("bag", help="bag folder")
    q.add_argument("--no-verify", action="store_true",
                   help="trust metadata.yaml instead of reading every message (faster on big bags)")
    q.set_defaults(func=lambda a: run_guarded(cmd_info, a))

    q = sub.add_parser("reindex", help="recover a bag whose recorder was killed (like ros2 bag reindex)",
                       description="Recover an MCAP bag left without metadata.yaml by a killed recorder: every "
                                   "complete chunk is kept (the recorder completes one at least every 0.5 s), the "
                                   "truncated tail dropped, the bag rewritten complete in place (the broken file kept "
                                   "as *.mcap.broken).")
    q.add_argument("bag", help="bag folder")
    q.set_defaults(func=lambda a: run_guarded(cmd_reindex, a))

    q = sub.add_parser("play", help="publish a bag's messages with their recorded timing",
                       description="Publish a bag's messages with their recorded timing and QoS.")
    q.add_argument("bag", help="bag folder")
    q.add_argument("-r", "--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    q.add_argument("-l", "--loop", action="store_true", help="play again and again until stopped")
    q.add_argument("--clock", nargs="?", type=float, const=40.0, default=None, metavar="HZ",
                   help="publish /clock with the bag's time at HZ (default 40) for use_sim_time nodes")
    q.add_argument("--topics", nargs="+", default=None, help="play only these topics")
    q.add_argument("-d", "--delay", type=float, default=0.0, help="wait this many seconds before playing")
    q.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="TIMEOUT",
                   help="before playing, wait up to TIMEOUT s until every topic has a subscriber")
    q.set_defaults(func=lambda a: run_guarded(cmd_play, a))


# --- record ----------------------------------------------------------------------------------

def _rosbags_qos(infos):
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from visirl_ros.bag import make_qos

    return [make_qos(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE,
                     i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                     max(1, int(i.qos_profile.depth))) for i in infos]


def cmd_record(args) -> int:
    from rclpy.qos import HistoryPolicy

    from visirl_ros import node as rosnode
    from visirl_ros.bag import BagWriter
    from visirl_ros.msgtypes import get_message_class

    if not args.all and not args.topics:
        raise CliError("give topics to record or -a/--all")
    wanted = [absolute_topic(t) for t in args.topics]
    exclude = re.compile(args.exclude_regex) if args.exclude_regex else None
    out = Path(args.output)

    stop = {"flag": False}

    def on_signal(signum, _frame) -> None:
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    last_rx = [time.monotonic()]
    stop_ns = [0]  # wall time (ns) of the stop request; 0 while recording
    after_stop: set[str] = set()
    try:
        if args.node_name:
            from visirl_ros.node import private_node

            named = private_node(args.node_name, enable_rosout=False)
            recorder = _first(named)
        else:
            recorder = tool_node("bag_record", signal_handlers=False)
        with recorder as node, BagWriter(out, args.storage) as bag:
            print(f"recording to {out} ({args.storage}); Ctrl-C to stop", file=sys.stderr, flush=True)
            subs = {}

            def subscribe_new() -> None:
                for name, types in node.get_topic_names_and_types():
                    if name in subs or not types or node.count_publishers(name) == 0:
                        continue
                    if args.all:
                        if exclude and exclude.search(name):
                            continue
                    elif name not in wanted:
                        continue
                    infos = node.get_publishers_info_by_topic(name)
                    qos = rosnode.qos_matching_publishers(node, name)
                    # Keep every sample until the callback has written it: nothing lost under load.
                    qos.history = HistoryPolicy.KEEP_ALL
                    bag.add_topic(name, types[0], _rosbags_qos(infos))

                    def on_raw(data, info, topic=name) -> None:
                        # Only what was published before the stop request goes in (see below).
                        if stop_ns[0] and info["source_timestamp"] > stop_ns[0]:
                            after_stop.add(topic)
                            return
                        bag.write(topic, info["received_timestamp"], data)
                        last_rx[0] = time.monotonic()

                    subs[name] = node.create_subscription(get_message_class(types[0]), name, on_raw, qos, raw=True)
                    print(f"subscribed to {name} [{types[0]}]", file=sys.stderr, flush=True)

            start = next_scan = time.monotonic()
            while not stop["flag"]:
                now = time.monotonic()
                if now >= next_scan:
                    subscribe_new()
                    next_scan = now + 0.25
                if args.max_duration and now - start >= args.max_duration:
                    break
                node.executor.spin_once(timeout_sec=0.05)
            # Drain: take what was published before the stop but is still queued (KEEP_ALL holds it),
            # until every topic has shown a newer message, or the queues stay quiet, or 5 s pass.
            stop_ns[0] = time.time_ns()
            last_rx[0] = time.monotonic()
            drain_until = time.monotonic() + 5.0
            while time.monotonic() < drain_until and not after_stop.issuperset(subs):
                node.executor.spin_once(timeout_sec=0.02)
                if time.monotonic() - last_rx[0] > 0.25:
                    break
            counts = dict(bag.counts)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    total = sum(counts.values())
    print(f"recorded {total} messages on {len(counts)} topics to {out}", file=sys.stderr)
    for name, n in sorted(counts.items()):
        print(f"  {name}: {n}", file=sys.stderr)
    return 0


@contextlib.contextmanager
def _first(ctx):
    with ctx as (node, _executor):
        yield node


def record_main(argv=None) -> int:
    """Console script `bag_record`: `./visirl bag record` as a launchable node (`- node: {pkg: visirl_ros2cli, exec:
    bag_record, args: "-a -o DIR"}`); the launch file's `-r __node:=NAME` names the recorder's node."""
    import argparse

    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    name = next((a.split(":=", 1)[1] for a in argv if a.startswith("__node:=")), None)
    rest = remove_ros_args(argv)[1:]
    parser = argparse.ArgumentParser(prog="bag_record")
    add_parser(parser.add_subparsers(dest="verb"))
    args = parser.parse_args(["bag", "record", *rest, *(["--node-name", name] if name else [])])
    return args.func(args)


def cmd_reindex(args) -> int:
    from visirl_ros.bag import recover_bag

    counts = recover_bag(args.bag)
    print(f"recovered {sum(counts.values())} messages on {len(counts)} topics in {args.bag}")
    for name, n in sorted(counts.items()):
        print(f"  {name}: {n}")
    return 0


# --- info ------------------------------------------------------------------------------------

def _human_size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def _fmt_time(ns: int) -> str:
    t = dt.datetime.fromtimestamp(ns / 1e9)
    return f"{t:%b %d %Y %H:%M:%S}.{t.microsecond // 1000:03d} ({ns / 1e9:.9f})"


def cmd_info(args) -> int:
    from visirl_ros.bag import BagReader

    with BagReader(args.bag) as bag:
        if not args.no_verify:
            bag.verify()
        topics = bag.topics()
        size = sum(f.stat().st_size for f in bag.files if f.exists())
        print(f"Files:             {', '.join(f.name for f in bag.files)}")
        print(f"Bag size:          {_human_size(size)}")
        print(f"Storage id:        {bag.storage}")
        print(f"Duration:          {bag.duration_ns / 1e9:.9f}s")
        print(f"Start:             {_fmt_time(bag.start_ns)}")
        print(f"End:               {_fmt_time(bag.end_ns)}")
        print(f"Messages:          {bag.message_count}")
        print("Topic information: ", end="")
        for k, t in enumerate(sorted(topics.values(), key=lambda t: t.name)):
            pad = "" if k == 0 else " " * 19
            print(f"{pad}Topic: {t.name} | Type: {t.type} | Count: {t.count} | Serialization Format: cdr")
        if not topics:
            print()
    return 0


# --- play ------------------------------------------------------------------------------------

def cmd_play(args) -> int:
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from visirl_ros.bag import BagReader, qos_is_reliable, qos_is_transient_local
    from visirl_ros.convert import ns_to_stamp
    from visirl_ros.msgtypes import get_message_class

    if args.rate <= 0:
        raise CliError("--rate must be positive")
    with BagReader(args.bag) as bag, tool_node("bag_play") as node:
        topics = bag.topics()
        if args.topics:
            wanted = [absolute_topic(t) for t in args.topics]
            missing = [t for t in wanted if t not in topics]
            if missing:
                raise CliError(f"{args.bag}: no topic {', '.join(missing)} in the bag")
            topics = {t: topics[t] for t in wanted}
        topics = {t: info for t, info in topics.items() if info.count > 0}
        pubs = {}
        for name, info in topics.items():
            reliable = qos_is_reliable(info.qos) or not info.qos
            # A reliable topic keeps every sample until each subscriber has acknowledged it (KEEP_ALL): with
            # KEEP_LAST a slow subscriber would silently lose the oldest unacknowledged ones during a fast play.
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
                depth=100,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if qos_is_transient_local(info.qos)
                else DurabilityPolicy.VOLATILE,
            )
            pubs[name] = node.create_publisher(get_message_class(info.type), name, qos)
        clock_pub = node.create_publisher(Clock, "/clock", 10) if args.clock else None

        if args.wait_for_subscribers:
            deadline = time.monotonic() + args.wait_for_subscribers
            while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() < deadline:
                node.executor.spin_once(timeout_sec=0.05)
            # Matched on our side does not yet mean the subscriber has matched us: a volatile reader that sees the
            # writer late starts after the samples already sent. A short settle closes that window.
            settle = time.monotonic() + 0.3
            while time.monotonic() < settle:
                node.executor.spin_once(timeout_sec=0.05)
        if args.delay:
            time.sleep(args.delay)

        played = 0
        t_start = time.monotonic()
        while True:
            t0_bag = bag.start_ns
            t0_wall = time.monotonic()
            next_clock = t0_wall
            for m in bag.messages(list(topics)):
                due = t0_wall + (m.timestamp_ns - t0_bag) / 1e9 / args.rate
                while True:
                    now = time.monotonic()
                    if clock_pub is not None and now >= next_clock:
                        bag_now = t0_bag + int((now - t0_wall) * args.rate * 1e9)
                        clock_pub.publish(Clock(clock=ns_to_stamp(min(bag_now, m.timestamp_ns))))
                        next_clock = now + 1.0 / args.clock
                    if now >= due:
                        break
                    wait = due - now
                    if clock_pub is not None:
                        wait = min(wait, max(0.0, next_clock - now))
                    time.sleep(min(wait, 0.05))
                if clock_pub is not None:
                    clock_pub.publish(Clock(clock=ns_to_stamp(m.timestamp_ns)))
                pubs[m.topic].publish(m.data)  # CDR bytes as recorded: no deserialisation
                played += 1
            if not args.loop:
                break
        for p in pubs.values():
            if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                if not p.wait_for_all_acked(Duration(seconds=10.0)):
                    print(f"warning: {p.topic_name}: not every subscriber acknowledged every message within 10 s",
                          file=sys.stderr)
    print(f"played {played} messages from {args.bag} in {time.monotonic() - t_start:.2f} s", file=sys.stderr)
    return 0
