"""QoS profiles of the graph (rclpy is imported when a profile is asked for, not before)."""
from __future__ import annotations

from .topics import EVENTS_TOPIC, is_latched


def qos_stream(depth: int = 100):
    """Lock-step data streams: reliable, volatile, keep-last ``depth``."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


STREAM_QOS = ("reliable", "best_effort")


def qos_generator_stream(kind: str = "reliable"):
    """The per-generator streams (``pmu``, ``true_state``, ``state_estimate``, ``excitation``):
    ``reliable`` (default; what lock-step equality is shown with) or ``best_effort`` (keep-last 10: a
    lost sample is lost, later ones are not held back behind it; real time over a lossy link)."""
    if kind == "reliable":
        return qos_stream()
    if kind != "best_effort":
        raise ValueError(f"stream QoS {kind!r}; choose {' or '.join(STREAM_QOS)}")
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def qos_latched(depth: int = 10):
    """Run control, metadata and controller type: reliable, transient-local (late joiners get it)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def qos_events():
    """/grid/events: reliable, transient-local, keep-last 1000 (a node's start-up events reach the
    recorder even when they are published before the recorder's subscription is matched)."""
    return qos_latched(depth=1000)


def qos_recorder(topic: str):
    """What the recorder subscribes with (compatible with every publisher of the graph)."""
    if topic == EVENTS_TOPIC:
        return qos_events()
    return qos_latched(depth=100) if is_latched(topic) else qos_stream(depth=1000)
