"""What every visirl ROS shell shares: start-up under the network rule, the Jazzy main() pattern,
QoS matched to the publishers of a topic, waiting on the graph, and log-once for bad input."""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Callable, Iterator, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from visirl_ros.ros_env import apply_network_defaults  # noqa: F401  (re-exported for shells)


@contextlib.contextmanager
def private_node(name: str, domain_id: int | None = None, signal_handlers: bool = False,
                 **node_kwargs) -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """A node in an rclpy Context of its own (in `domain_id` if given) with its executor; all shut down
    on exit. For tools, recorders and benches that share a process with other rclpy users."""
    apply_network_defaults()
    context = Context()
    rclpy.init(args=[], context=context, domain_id=domain_id,  # not sys.argv: its ROS arguments are not ours
               signal_handler_options=SignalHandlerOptions.ALL if signal_handlers else SignalHandlerOptions.NO)
    node = rclpy.create_node(name, context=context, **node_kwargs)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


def init(args: Sequence[str] | None = None, context: Context | None = None,
         signal_handlers: bool = True) -> None:
    """`rclpy.init` after applying the network rule (LOCALHOST discovery, a domain id)."""
    apply_network_defaults()
    rclpy.init(
        args=list(args) if args is not None else None,
        context=context,
        signal_handler_options=SignalHandlerOptions.ALL if signal_handlers else SignalHandlerOptions.NO,
    )


def main_for(node_factory: Callable[[], Node]) -> Callable[[Sequence[str] | None], int]:
    """A console-script `main(argv)` for a node class, in the Jazzy shape.

    init, build the node, spin; KeyboardInterrupt (Ctrl-C) and ExternalShutdownException (SIGTERM) end
    the spin quietly, as does a callback or a take failing because the context was (or, within 0.5 s, is) shut
    down under it; finally destroy the node and `try_shutdown`. A `ValueError`/`FileNotFoundError`
    raised while building the node (bad parameter, missing checkpoint) is printed as one line, exit 2.
    """

    def main(argv: Sequence[str] | None = None) -> int:
        init(sys.argv if argv is None else argv)
        node = None
        code = 0
        try:
            node = node_factory()
            rclpy.spin(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except (ValueError, FileNotFoundError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            code = 2
        except Exception:
            # A SIGTERM/SIGINT shuts the context down under a running callback or a take (its publish, or the
            # message's conversion, then fails): that is a normal stop. The shutdown completes a moment after
            # the signal, so wait briefly for it before calling anything else a real error.
            if _still_running(grace=0.5):
                raise
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
        return code

    return main


def _still_running(grace: float) -> bool:
    """Whether rclpy's default context is still up after up to `grace` s (False as soon as it shuts down)."""
    deadline = time.monotonic() + grace
    while rclpy.ok():
        if time.monotonic() >= deadline:
            return True
        time.sleep(0.02)
    return False


def qos_matching_publishers(node: Node, topic: str, depth: int = 10) -> QoSProfile:
    """A subscription QoS that matches every current publisher of `topic` (as ros2 topic echo does).

    Reliable only if all publishers are reliable (a reliable reader never matches a best-effort writer);
    transient-local only if all are (then late joiners still get latched data such as camera_info).
    """
    infos = node.get_publishers_info_by_topic(topic)
    reliable = bool(infos) and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


#: Default deadline for waiting on the graph; discovery of a newcomer takes up to ~0.8 s with our
#: Fast DDS profile and ~3.5 s without, so this leaves a wide margin.
DEFAULT_TIMEOUT_S = 10.0


def synced_subscriptions(node: Node, topics: Sequence[tuple[type, str]], callback: Callable[..., None],
                         qos: QoSProfile):
    """Subscribe to each (message type, topic) and call `callback(*messages)` once all of them have a message
    with the same header stamp (visirl_ros.sync.ExactTimeSync, returned)."""
    from visirl_ros.convert import stamp_to_ns
    from visirl_ros.sync import ExactTimeSync

    sync = ExactTimeSync(len(topics), callback)
    for slot, (cls, topic) in enumerate(topics):
        node.create_subscription(cls, topic, lambda m, slot=slot: sync.add(slot, stamp_to_ns(m.header.stamp), m),
                                 qos)
    return sync


def spin_until(executor, predicate: Callable[[], bool], timeout: float = DEFAULT_TIMEOUT_S,
               step: float = 0.02) -> bool:
    """Spin `executor` until `predicate()` is true; False if `timeout` seconds pass first."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        executor.spin_once(timeout_sec=step)


def wait_for_topic(node: Node, topic: str, timeout: float, executor=None) -> list[str]:
    """Spin until `topic` has a publisher (or `timeout` passes); returns its type names ([] if none)."""
    executor = executor or node.executor or _own_executor(node)
    deadline = time.monotonic() + timeout
    while True:
        types = dict(node.get_topic_names_and_types()).get(topic, [])
        if types and node.count_publishers(topic) > 0:
            return list(types)
        if time.monotonic() >= deadline:
            return list(types)
        executor.spin_once(timeout_sec=0.05)


def discover(node: Node, max_seconds: float, settle: float = 0.4, executor=None) -> list[tuple[str, list[str]]]:
    """Spin until the topic graph has stopped changing for `settle` s while every other node's endpoints are
    known (at most `max_seconds`). A node's name arrives before its endpoints (Fast DDS announces them apart;
    under load the endpoints can come seconds later): a node without a single known publisher (every rclpy
    node has /rosout) is not discovered yet."""
    executor = executor or node.executor or _own_executor(node)
    deadline = time.monotonic() + max_seconds
    last, last_change = None, time.monotonic()
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        now = sorted((n, sorted(t)) for n, t in node.get_topic_names_and_types())
        if now != last:
            last, last_change = now, time.monotonic()
        elif time.monotonic() - last_change >= settle and _others_known(node):
            break
    return sorted((n, sorted(t)) for n, t in node.get_topic_names_and_types())


def _others_known(node: Node) -> bool:
    """At least one other node in the graph, and a publisher known of each."""
    others = [(n, ns) for n, ns in node.get_node_names_and_namespaces()
              if (n, ns) != (node.get_name(), node.get_namespace())]
    try:
        return bool(others) and all(node.get_publisher_names_and_types_by_node(n, ns) for n, ns in others)
    except Exception:  # a node that left between the two calls: look again
        return False


def _own_executor(node: Node) -> SingleThreadedExecutor:
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    return executor
