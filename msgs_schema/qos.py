"""QoS profiles of the graph (rclpy is imported when a profile is asked for, not before)."""
from __future__ import annotations

from .topics import EVENTS_TOPIC, LATCHED_TOPICS


def qos_stream(depth: int = 100):
    """Lock-step data streams: reliable, volatile, keep-last ``depth``."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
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
    return qos_latched(depth=100) if topic in LATCHED_TOPICS else qos_stream(depth=1000)
