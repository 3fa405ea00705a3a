"""Topic and node names of the graph, and the ROS type each topic carries.

One namespace per generator (``/g07/pmu``, ``/g07/state_estimate``, ``/g07/excitation``,
``/g07/controller_type``, ``/g07/true_state``), grid-wide monitoring (``/grid/...``), run control
and metadata (``/run/...``) and ``/clock``.  Every topic name is absolute, so a node's own
namespace never changes what it publishes or subscribes to.
"""
from __future__ import annotations

from .errors import SchemaError

N_GEN = 16
N_BUS = 68


def gen_ns(gen: int) -> str:
    g = int(gen)
    if not 1 <= g <= N_GEN:
        raise SchemaError(f"no generator {gen}: generators are 1..{N_GEN}")
    return f"/g{g:02d}"


def pmu_topic(gen):
    return f"{gen_ns(gen)}/pmu"


def estimate_topic(gen):
    return f"{gen_ns(gen)}/state_estimate"


def excitation_topic(gen):
    return f"{gen_ns(gen)}/excitation"


def controller_type_topic(gen):
    return f"{gen_ns(gen)}/controller_type"


def true_state_topic(gen):
    """True plant states of one generator (published for the generators whose DSE node relays the
    true states, ``model:=true``; controllers then see exactly what the in-process loop gives them)."""
    return f"{gen_ns(gen)}/true_state"


BUS_PHASORS_TOPIC = "/grid/bus_phasors"
PLANT_STATE_TOPIC = "/grid/plant_state"
APPLIED_TOPIC = "/grid/applied_excitation"
STEP_STATS_TOPIC = "/grid/step_stats"
EVENTS_TOPIC = "/grid/events"
CLOCK_TOPIC = "/clock"
RUN_CONTROL_TOPIC = "/run/control"
RUN_METADATA_TOPIC = "/run/metadata"

# default node names (namespace, name); a launch description may name nodes otherwise
SIM_NODE = ("/grid", "sim")
RECORDER_NODE = ("/run", "recorder")


def dse_node_name(gen):
    return (gen_ns(gen), "dse")


def controller_node_name(gen):
    return (gen_ns(gen), "controller")


def generator_topics(gen) -> dict:
    return {"pmu": pmu_topic(gen), "state_estimate": estimate_topic(gen),
            "excitation": excitation_topic(gen), "controller_type": controller_type_topic(gen),
            "true_state": true_state_topic(gen)}


ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
STRING_TYPE = "std_msgs/msg/String"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


def all_topics(n_gen: int = N_GEN) -> dict:
    """Every topic of the graph -> ROS type name (what the recorder records)."""
    out = {}
    for g in range(1, n_gen + 1):
        out[pmu_topic(g)] = ARRAY_TYPE
        out[estimate_topic(g)] = ARRAY_TYPE
        out[excitation_topic(g)] = ARRAY_TYPE
        out[controller_type_topic(g)] = STRING_TYPE
        out[true_state_topic(g)] = ARRAY_TYPE
    for t in (BUS_PHASORS_TOPIC, PLANT_STATE_TOPIC, APPLIED_TOPIC, STEP_STATS_TOPIC):
        out[t] = ARRAY_TYPE
    out[EVENTS_TOPIC] = STRING_TYPE
    out[RUN_CONTROL_TOPIC] = STRING_TYPE
    out[RUN_METADATA_TOPIC] = STRING_TYPE
    out[CLOCK_TOPIC] = CLOCK_TYPE
    return out


LATCHED_TOPICS = frozenset([RUN_CONTROL_TOPIC, RUN_METADATA_TOPIC] +
                           [controller_type_topic(g) for g in range(1, N_GEN + 1)])
