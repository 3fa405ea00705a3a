"""A mixed deployment: LYPF2 on the New England machines, the analog PSS on the others; the
New England generators estimated by their own sixth-order UKF, the others fed their true states.

    python launch/mixed_laws.py                              (3 s of the bus-54 fault, bags/mixed_laws)
    python launch/mixed_laws.py duration:=5 record:=bags/m5 --overwrite
    lyapgrid launch --file launch/mixed_laws.py duration:=5

Three processes, as ROS users group nodes into containers: the simulator, every estimator, every
controller.  The launch arguments are the keyword arguments of generate_launch_description.
"""
import sys

from lyapgrid.launch import LaunchDescription, Node, Process, Record, main

NEW_ENGLAND = range(1, 10)          # G1..G9 (NETS); G10..G16: New York and the equivalent areas


def generate_launch_description(duration=3.0, scenario="fault54", seed=0, record="bags/mixed_laws"):
    sim = Node(package="grid_sim_node", executable="sim", name="sim", namespace="/grid",
               parameters={"scenario": scenario, "duration": duration, "seed": seed, "tve_pct": 0.1})
    estimators, controllers = [], []
    for g in range(1, 17):
        ns = f"/g{g:02d}"
        estimators.append(Node(package="dse_node", executable="dse", name="dse", namespace=ns,
                               parameters={"generator": g, "model": "sixth" if g in NEW_ENGLAND else "true"}))
        controllers.append(Node(package="lyap_controller_node", executable="controller", name="controller",
                                namespace=ns, parameters={"generator": g,
                                                          "controller_type": "LYPF2" if g in NEW_ENGLAND else "PSS"}))
    return LaunchDescription(
        [sim] + estimators + controllers,
        processes=[Process("sim", ["/grid/sim"]),
                   Process("estimators", [f"/g{g:02d}/dse" for g in range(1, 17)]),
                   Process("controllers", [f"/g{g:02d}/controller" for g in range(1, 17)])],
        record=Record(record, storage="mcap"))


if __name__ == "__main__":
    sys.exit(main(generate_launch_description))
