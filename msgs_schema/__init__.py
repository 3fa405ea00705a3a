"""The one contract between the nodes, the recorder and the analysis (see docs/ros_graph.md).

* :mod:`.topics`   topic and node names, the ROS type of each topic;
* :mod:`.layouts`  the field order of every Float64MultiArray kind (:class:`ArraySchema`), its
  validation, the excitation mode and law codes;
* :mod:`.cdr`      the serialized form (what raw subscriptions get and the recorder writes);
* :mod:`.qos`      QoS profiles;
* :mod:`.strings`  JSON String messages (events, controller type, run control, metadata);
* :mod:`.signals`  the per-generator messages as the typed signals of ``machine_models.signals``;
* :mod:`.context`  a generator's context file.

Everything is re-exported here (``from msgs_schema import PMU, decode, qos_stream``).  Nothing here
imports the simulator; rclpy message types are imported lazily, so the bag reader can use it
without a ROS context.
"""
from __future__ import annotations

from machine_models import SIXTH_STATES  # noqa: F401  (re-exported: the estimate's state order)

from .cdr import (clock_seconds, decode, decode_raw, encode_raw, encode_rows_raw, encode_values_raw,  # noqa: F401
                  parse_cdr_array, unpack_raw)
from .context import context_kwargs, context_record, load_context  # noqa: F401
from .errors import SchemaError  # noqa: F401
from .layouts import (APPLIED, BUS_PHASORS, ESTIMATE, EXCITATION, LAYOUT_VERSIONS, MODES, PLANT_STATE,  # noqa: F401
                      PLANT_STATE_ROWS, PMU, SCHEMAS, STEP_STATS, TRUE_STATE, ArraySchema, as_dict, check_values,
                      encode, grid_schemas, law_code, law_codes, pack, parse_label, schema_for_topic, unpack,
                      validate)
from .qos import STREAM_QOS, qos_events, qos_generator_stream, qos_latched, qos_recorder, qos_stream  # noqa: F401
from .signals import (command, command_values, decode_command, decode_estimate, decode_pmu, estimate,  # noqa: F401
                      estimate_values, measurement, pmu_values)
from .strings import JSON_VERSION, decode_json, encode_json, jsonable  # noqa: F401
from .topics import (APPLIED_TOPIC, ARRAY_TYPE, BUS_PHASORS_TOPIC, CLOCK_TOPIC, CLOCK_TYPE, EVENTS_TOPIC,  # noqa: F401
                     LATCHED_TOPICS, MAX_GEN, N_BUS, N_GEN, PLANT_STATE_TOPIC, RECORDER_NODE, RUN_CONTROL_TOPIC,
                     RUN_METADATA_TOPIC, SIM_NODE, STEP_STATS_TOPIC, STRING_TYPE, all_topics, controller_node_name,
                     controller_type_topic, dse_node_name, estimate_topic, excitation_topic, gen_ns,
                     generator_of_topic, generator_topics, is_latched, pmu_topic, true_state_topic)

_validate = validate          # the names the single module had before the split
_check_values = check_values


def __getattr__(name):        # LAW_CODES: derived from the controller registry on first use
    if name == "LAW_CODES":
        return law_codes()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted({n for n in dir() if not n.startswith("_")} | {"LAW_CODES"})
