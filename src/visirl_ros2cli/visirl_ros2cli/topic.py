"""`./visirl topic list|info|echo|hz|pub` — the `ros2 topic` verbs, on rclpy alone."""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections import deque

import yaml

from visirl_ros2cli.common import CliError, absolute_topic, run_guarded, to_yaml, tool_node

#: How long a tool waits for the graph to tell it about a topic before calling it unknown.
DEFAULT_DISCOVERY_S = 3.0


def add_parser(verbs) -> None:
    p = verbs.add_parser("topic", help="inspect and publish topics (like ros2 topic)",
                         description="Inspect and publish topics, like `ros2 topic`.")
    sub = p.add_subparsers(dest="topic_verb", required=True, metavar="<list|info|echo|hz|pub>")

    q = sub.add_parser("list", help="list the topics in the graph", description="List the topics in the graph.")
    q.add_argument("-t", "--show-types", action="store_true", help="show each topic's type")
    q.add_argument("-c", "--count-topics", action="store_true", help="print only the number of topics")
    q.add_argument("--spin-time", type=float, default=DEFAULT_DISCOVERY_S,
                   help="at most this many seconds to wait for discovery (default %(default)s)")
    q.set_defaults(func=lambda a: run_guarded(cmd_list, a))

    q = sub.add_parser("info", help="type, publishers and subscriptions of a topic",
                       description="Print a topic's type and its publisher and subscription counts.")
    q.add_argument("topic", help="topic name, e.g. /joint_states")
    q.add_argument("-v", "--verbose", action="store_true", help="list each endpoint with node name and QoS")
    q.add_argument("--spin-time", type=float, default=DEFAULT_DISCOVERY_S, help="discovery wait (s)")
    q.set_defaults(func=lambda a: run_guarded(cmd_info, a))

    q = sub.add_parser("echo", help="print messages of a topic as YAML",
                       description="Print the messages of a topic as YAML documents separated by '---'. "
                                   "The type is resolved from the graph unless given.")
    q.add_argument("topic", help="topic name, e.g. /joint_states")
    q.add_argument("type", nargs="?", help="message type (e.g. sensor_msgs/msg/Image); default: from the graph")
    q.add_argument("--once", action="store_true", help="print one message and exit")
    q.add_argument("-n", "--count", type=int, default=0, help="exit after this many messages")
    q.add_argument("--field", help="print only this field (dotted path, e.g. header.stamp)")
    q.add_argument("--no-arr", action="store_true", help="print array lengths instead of their contents")
    q.add_argument("--no-str", action="store_true", help="print string lengths instead of their contents")
    q.add_argument("--truncate-length", type=int, default=128,
                   help="cut arrays and strings longer than this (default %(default)s; 0 = never)")
    q.add_argument("--timeout", type=float, default=0.0,
                   help="fail if no message arrives within this many seconds (default: wait forever)")
    q.add_argument("--spin-time", type=float, default=DEFAULT_DISCOVERY_S,
                   help="discovery wait before an unknown topic is an error (s)")
    q.set_defaults(func=lambda a: run_guarded(cmd_echo, a))

    q = sub.add_parser("hz", help="measure the publishing rate of a topic",
                       description="Print the rate at which messages arrive, with min/max/std of the periods.")
    q.add_argument("topic", help="topic name, e.g. /joint_states")
    q.add_argument("-w", "--window", type=int, default=10000, help="number of periods in the window")
    q.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (default: run)")
    q.add_argument("--spin-time", type=float, default=DEFAULT_DISCOVERY_S, help="discovery wait (s)")
    q.set_defaults(func=lambda a: run_guarded(cmd_hz, a))

    q = sub.add_parser("pub", help="publish a message given as YAML",
                       description="Publish a message given as YAML, e.g. "
                                   "`./visirl topic pub /chatter std_msgs/msg/String \"{data: hi}\" --once`. "
                                   "A Header given as 'auto' or a Time given as 'now' gets the current time.")
    q.add_argument("topic", help="topic name, e.g. /joint_states")
    q.add_argument("type", help="message type, e.g. std_msgs/msg/String")
    q.add_argument("values", nargs="?", default="{}", help="field values as YAML (default: all defaults)")
    q.add_argument("-r", "--rate", type=float, default=1.0, help="publishing rate in Hz (default %(default)s)")
    q.add_argument("-1", "--once", action="store_true", help="publish one message and exit")
    q.add_argument("-t", "--times", type=int, default=0, help="publish this many messages and exit")
    q.add_argument("-w", "--wait-matching-subscriptions", type=int, default=None,
                   help="wait for this many subscriptions before publishing (default 1 with --once/--times, else 0)")
    q.add_argument("--wait-timeout", type=float, default=10.0,
                   help="give up waiting for subscriptions after this many seconds (default %(default)s)")
    q.add_argument("--qos-reliability", choices=["reliable", "best_effort"], default="reliable",
                   help="the publisher's reliability QoS (default %(default)s)")
    q.add_argument("--qos-durability", choices=["volatile", "transient_local"], default="volatile",
                   help="the publisher's durability QoS (default %(default)s; transient_local: late joiners get it)")
    q.set_defaults(func=lambda a: run_guarded(cmd_pub, a))


# --- list / info -----------------------------------------------------------------------------

def cmd_list(args) -> int:
    from visirl_ros import node as rosnode

    with tool_node("topic_list") as node:
        topics = rosnode.discover(node, args.spin_time)
    if args.count_topics:
        print(len(topics))
        return 0
    for name, types in topics:
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def cmd_info(args) -> int:
    from visirl_ros import node as rosnode

    topic = absolute_topic(args.topic)
    with tool_node("topic_info") as node:
        types = rosnode.wait_for_topic(node, topic, args.spin_time)
        if not types:
            raise CliError(f"unknown topic '{topic}' (not in the graph after {args.spin_time:g} s)")
        # Node names reach the graph a little after the endpoints; give them a moment.
        deadline = time.monotonic() + 1.5
        while True:
            pubs = node.get_publishers_info_by_topic(topic)
            subs = node.get_subscriptions_info_by_topic(topic)
            if time.monotonic() > deadline or all(i.node_name != "_NODE_NAME_UNKNOWN_" for i in pubs + subs):
                break
            node.executor.spin_once(timeout_sec=0.05)
    print(f"Type: {', '.join(types)}")
    print(f"Publisher count: {len(pubs)}")
    if args.verbose:
        _print_endpoints(pubs)
    print(f"Subscription count: {len(subs)}")
    if args.verbose:
        _print_endpoints(subs)
    return 0


def _print_endpoints(infos) -> None:
    for info in infos:
        q = info.qos_profile
        print()
        print(f"  Node name: {info.node_name}")
        print(f"  Node namespace: {info.node_namespace}")
        print(f"  Topic type: {info.topic_type}")
        print(f"  Endpoint type: {info.endpoint_type.name}")
        print("  QoS profile:")
        print(f"    Reliability: {q.reliability.name}")
        print(f"    History (Depth): {q.history.name} ({q.depth})")
        print(f"    Durability: {q.durability.name}")
    if infos:
        print()


# --- echo ------------------------------------------------------------------------------------

def _resolve_type(node, topic: str, given: str | None, spin_time: float) -> type:
    from visirl_ros import node as rosnode
    from visirl_ros.msgtypes import get_message_class

    if given:
        return get_message_class(given)
    types = rosnode.wait_for_topic(node, topic, spin_time)
    if not types:
        raise CliError(f"unknown topic '{topic}' (no publisher seen within {spin_time:g} s; "
                       "give the type to wait for one)")
    if len(types) > 1:
        raise CliError(f"topic '{topic}' has several types ({', '.join(types)}); give one")
    return get_message_class(types[0])


def cmd_echo(args) -> int:
    from visirl_ros import node as rosnode
    from visirl_ros.msgtypes import get_field, to_plain

    topic = absolute_topic(args.topic)
    limit = 1 if args.once else max(0, args.count)
    trunc = args.truncate_length if args.truncate_length > 0 else None
    received = 0

    def on_message(msg) -> None:
        nonlocal received
        value = get_field(msg, args.field) if args.field else msg
        data = to_plain(value, "", trunc, args.no_arr, args.no_str)
        sys.stdout.write(to_yaml(data))
        sys.stdout.write("---\n")
        sys.stdout.flush()
        received += 1

    with tool_node("topic_echo") as node:
        cls = _resolve_type(node, topic, args.type, args.spin_time)
        qos = rosnode.qos_matching_publishers(node, topic, depth=100)
        node.create_subscription(cls, topic, on_message, qos)
        start = time.monotonic()
        while not limit or received < limit:
            node.executor.spin_once(timeout_sec=0.1)
            if args.timeout and received == 0 and time.monotonic() - start > args.timeout:
                raise CliError(f"no message on '{topic}' within {args.timeout:g} s")
    return 0


# --- hz --------------------------------------------------------------------------------------

class RateMeter:
    """Arrival-time statistics over a sliding window of periods (what `ros2 topic hz` prints)."""

    def __init__(self, window: int):
        self.periods: deque[float] = deque(maxlen=max(1, window))
        self.last: float | None = None
        self.count = 0

    def tick(self, t: float) -> None:
        if self.last is not None:
            self.periods.append(t - self.last)
        self.last = t
        self.count += 1

    def stats(self) -> dict | None:
        if not self.periods:
            return None
        mean = statistics.fmean(self.periods)
        return {
            "rate": 1.0 / mean if mean > 0 else math.inf,
            "min": min(self.periods),
            "max": max(self.periods),
            "std": statistics.pstdev(self.periods),
            "window": len(self.periods) + 1,
        }

    @staticmethod
    def format(s: dict) -> str:
        return (f"average rate: {s['rate']:.3f}\n"
                f"\tmin: {s['min']:.3f}s max: {s['max']:.3f}s std dev: {s['std']:.5f}s window: {s['window']}")


def cmd_hz(args) -> int:
    from visirl_ros import node as rosnode
    from visirl_ros.msgtypes import get_message_class

    topic = absolute_topic(args.topic)
    meter = RateMeter(args.window)
    with tool_node("topic_hz") as node:
        types = rosnode.wait_for_topic(node, topic, args.spin_time)
        if not types:
            raise CliError(f"unknown topic '{topic}' (no publisher seen within {args.spin_time:g} s)")
        qos = rosnode.qos_matching_publishers(node, topic, depth=100)
        node.create_subscription(get_message_class(types[0]), topic, lambda _raw: meter.tick(time.monotonic()),
                                 qos, raw=True)
        start = next_print = time.monotonic()
        while not args.duration or time.monotonic() - start < args.duration:
            node.executor.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            if now >= next_print + 1.0:
                next_print = now
                s = meter.stats()
                print(RateMeter.format(s) if s else "no new messages", flush=True)
    s = meter.stats()
    if args.duration:
        if not s:
            raise CliError(f"fewer than 2 messages on '{topic}' in {args.duration:g} s")
        print(RateMeter.format(s), flush=True)
    return 0


# --- pub -------------------------------------------------------------------------------------

def cmd_pub(args) -> int:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from visirl_ros.msgtypes import get_message_class, message_to_dict, set_message_fields

    topic = absolute_topic(args.topic)
    cls = get_message_class(args.type)
    try:
        values = yaml.safe_load(args.values) if args.values.strip() else {}
    except yaml.YAMLError as exc:
        raise CliError(f"values are not valid YAML: {str(exc).splitlines()[0]}") from None
    set_message_fields(cls(), values)  # validate before touching the graph
    times = 1 if args.once else max(0, args.times)
    wait_n = args.wait_matching_subscriptions
    if wait_n is None:
        wait_n = 1 if times else 0
    if args.rate <= 0:
        raise CliError("--rate must be positive")
    qos = QoSProfile(
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE if args.qos_reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if args.qos_durability == "transient_local"
                    else DurabilityPolicy.VOLATILE),
    )
    with tool_node("topic_pub") as node:
        pub = node.create_publisher(cls, topic, qos)
        if wait_n:
            print(f"waiting for {wait_n} matching subscription(s) on {topic}...", file=sys.stderr)
            deadline = time.monotonic() + args.wait_timeout
            while pub.get_subscription_count() < wait_n:
                if time.monotonic() > deadline:
                    raise CliError(f"no {wait_n} subscription(s) on '{topic}' within {args.wait_timeout:g} s")
                node.executor.spin_once(timeout_sec=0.05)
        print("publisher: beginning loop", file=sys.stderr)
        period = 1.0 / args.rate
        n = 0
        next_t = time.monotonic()
        while not times or n < times:
            msg = set_message_fields(cls(), values)  # fresh message: 'now'/'auto' stamps per message
            pub.publish(msg)
            n += 1
            print(f"publishing #{n}: {message_to_dict(msg, truncate_length=16)}", flush=True)
            if times and n >= times:
                break
            next_t += period
            while time.monotonic() < next_t:
                node.executor.spin_once(timeout_sec=max(0.0, min(0.05, next_t - time.monotonic())))
        if qos.reliability == ReliabilityPolicy.RELIABLE:
            from rclpy.duration import Duration

            pub.wait_for_all_acked(Duration(seconds=2.0))
    return 0
