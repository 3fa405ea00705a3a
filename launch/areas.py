"""One process per area, as a utility would deploy one control cabinet per area: the estimators and
controllers of New England (G1-G9), New York (G10-G13) and the equivalent areas (G14-G16) run in
three processes beside the simulator; G13's controller (the largest machine) in a process of its own.
Every generator is estimated; LYPF1 everywhere except G13, which keeps its analog PSS.  The bag is
sqlite3 (rosbag2's older default), for tools that want it.

    python launch/areas.py                            (2 s of the bus-54 fault, bags/areas)
    lyapgrid launch --file launch/areas.py duration:=10 scenario:=fault27 record:=bags/areas27
"""
import sys

from lyapgrid.launch import LaunchDescription, Node, Process, Record, main

AREAS = {"new_england": range(1, 10), "new_york": range(10, 14), "equivalents": range(14, 17)}


def generate_launch_description(duration=2.0, scenario="fault54", record="bags/areas", tve_pct=0.1):
    nodes = [Node(package="grid_sim_node", executable="sim", name="sim", namespace="/grid",
                  parameters={"scenario": scenario, "duration": duration, "tve_pct": tve_pct})]
    for g in range(1, 17):
        ns = f"/g{g:02d}"
        nodes.append(Node(package="dse_node", executable="dse", name="dse", namespace=ns,
                          parameters={"generator": g, "model": "sixth"}))
        nodes.append(Node(package="lyap_controller_node", executable="controller", name="controller", namespace=ns,
                          parameters={"generator": g, "controller_type": "PSS" if g == 13 else "LYPF1"}))
    processes = [Process("sim", ["/grid/sim"])]
    for area, gens in AREAS.items():
        processes.append(Process(area, [f"/g{g:02d}/{role}" for g in gens for role in ("dse", "controller")
                                        if (g, role) != (13, "controller")]))
    processes.append(Process("g13_controller", ["/g13/controller"]))
    return LaunchDescription(nodes, processes=processes, record=Record(record, storage="sqlite3"))


if __name__ == "__main__":
    sys.exit(main(generate_launch_description))
