"""A DDS participant that looks at a graph for a while (run inside a network namespace by the tests).

    python tests/netns_probe.py --domain N --seconds 4 --out probe.json [--profile fastdds.xml] [--publish]

Prints nothing; writes {"nodes": [...], "pmu7_publishers": n, "excitation7_subscribers": n, "t0", "t1"}
(``t0``/``t1``: wall time of the first and last look).  Without ``--profile`` it uses Fast DDS's
defaults (multicast discovery: what any ROS 2 user on the network gets).  ``--publish`` sends a
malformed command on /g07/excitation twice a second (a node of the graph that received it would
reject and count it).  ``--pause RUN_ID`` pauses that run while it looks and resumes it at the end
(a participant inside the peer set controls the run; the others' look is then not a race with its end).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--profile", default=None)
    ap.add_argument("--publish", action="store_true")
    ap.add_argument("--pause", default=None, metavar="RUN_ID")
    a = ap.parse_args(argv)
    for k in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "FASTDDS_BUILTIN_TRANSPORTS",
              "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS"):
        os.environ.pop(k, None)
    if a.profile:
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = a.profile
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    else:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    rclpy.init(domain_id=a.domain)
    node = Node(f"probe_{os.getpid()}")
    pub = node.create_publisher(Float64MultiArray, "/g07/excitation", 10) if a.publish else None
    ctl = None
    if a.pause:
        import msgs_schema as ms
        from std_msgs.msg import String
        ctl = node.create_publisher(String, ms.RUN_CONTROL_TOPIC, ms.qos_latched())
        end = time.time() + 10
        while time.time() < end and ctl.get_subscription_count() < 1:
            rclpy.spin_once(node, timeout_sec=0.05)
        ctl.publish(ms.encode_json("run_control", 0, 0.0, command="pause", run_id=a.pause))
    seen, t0, n_pmu, n_exc = set(), time.time(), 0, 0
    end = t0 + a.seconds
    last_pub = 0.0
    while time.time() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        seen |= {(ns.rstrip("/") + "/" + n) for n, ns in node.get_node_names_and_namespaces()}
        n_pmu = max(n_pmu, node.count_publishers("/g07/pmu"))
        n_exc = max(n_exc, node.count_subscribers("/g07/excitation"))
        if pub is not None and time.time() - last_pub > 0.5:
            bad = Float64MultiArray(data=[1.0, 2.0, 3.0])
            bad.layout.dim = [MultiArrayDimension(label="not-an-excitation", size=3, stride=3)]
            pub.publish(bad)
            last_pub = time.time()
    out = {"nodes": sorted(seen - {f"/{node.get_name()}"}), "pmu7_publishers": n_pmu,
           "excitation7_subscribers": n_exc, "t0": t0, "t1": time.time(), "paused": ctl is not None}
    if ctl is not None:
        import msgs_schema as ms
        ctl.publish(ms.encode_json("run_control", 0, 0.0, command="resume", run_id=a.pause))
        end = time.time() + 1.0
        while time.time() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()
    with open(a.out, "w") as f:
        json.dump(out, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
