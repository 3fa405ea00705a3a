"""Topic and node names of the graph, and the ROS type each topic carries.

One namespace per generator (``/g07/pmu``, ``/g07/state_estimate``, ``/g07/excitation``,
``/g07/controller_type``, ``/g07/true_state``), grid-wide monitoring (``/grid/...``), run control
and metadata (``/run/...``) and ``/clock``.  Every topic name is absolute, so a node's own
namespace never changes what it publishes or subscribes to.

Generators are numbered 1..n in the case's machine order; the namespace is ``/g`` and at least two
digits (``/g07``, ``/g29``, ``/g100``), so the 68-bus names stay as they are and a case past 99
machines still gets one distinct name per machine (readers go by number, never by sorting names).
``N_GEN`` and ``N_BUS`` are the sizes of the default case (the 68-bus system); a run of another case
carries its own (``n_gen``, ``n_bus``, ``generators`` in the run metadata).
"""
from __future__ import annotations

from .errors import SchemaError

N_GEN = 16
N_BUS = 68
MAX_GEN = 9999      # the largest generator number a node's parameter accepts (its context file says which machine)


def gen_ns(gen: int) -> str:
    g = int(gen)
    if g < 1 or g != gen:
        raise SchemaError(f"no generator {gen!r}: generators are numbered 1, 2, ...")
    return f"/g{g:02d}"


def generator_of_topic(topic: str) -> int | None:
    """The generator number of a per-generator topic (``/g07/pmu`` -> 7), None for any other topic."""
    head, _, _ = topic.lstrip("/").partition("/")
    return int(head[1:]) if head[:1] == "g" and head[1:].isdigit() and int(head[1:]) >= 1 else None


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


def all_topics(generators=N_GEN) -> dict:
    """Every topic of the graph -> ROS type name (what the recorder records).  ``generators``: the
    generators that have nodes (a count n for 1..n, or their numbers)."""
    out = {}
    gens = range(1, int(generators) + 1) if isinstance(generators, int) else generators
    for g in gens:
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


def is_latched(topic: str) -> bool:
    """Topics published transient-local (a late subscriber gets the last value): run control and
    metadata, and every generator's controller type."""
    return topic in (RUN_CONTROL_TOPIC, RUN_METADATA_TOPIC) or (
        topic.endswith("/controller_type") and generator_of_topic(topic) is not None)


LATCHED_TOPICS = frozenset([RUN_CONTROL_TOPIC, RUN_METADATA_TOPIC] +
                           [controller_type_topic(g) for g in range(1, N_GEN + 1)])   # the 68-bus set
