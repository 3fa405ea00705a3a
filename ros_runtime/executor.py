"""One EventsExecutor per process, always spun with a finite timeout.

``rclpy.experimental.EventsExecutor`` is the fastest executor on these machines (docs/ros_graph.md,
Speed), but ``spin()`` or a spin without a timeout never runs timers, burns a core and ignores
SIGINT: every wait here is a loop of ``spin_once(timeout_sec=...)``.
"""
from __future__ import annotations

import time


def make_executor(context):
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_until_shutdown(executor, context, period_s: float = 0.1):
    """Serve callbacks until the context shuts down (SIGINT/SIGTERM through rclpy, or teardown)."""
    from rclpy.executors import ExternalShutdownException
    try:
        while context.ok():
            executor.spin_once(timeout_sec=period_s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def spin_for(executor, seconds: float, period_s: float = 0.05):
    """Serve callbacks for ``seconds`` of wall time (e.g. to let the last messages go out)."""
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return
        executor.spin_once(timeout_sec=min(period_s, left))
