"""Node parameters declared with descriptors: read-only where they cannot change, ranges for numbers.

rclpy enforces both: setting a read-only parameter, or a number outside its range, through the
parameter services is refused with a reason, and an out-of-range start-up value fails the declare.
"""
from __future__ import annotations


def declare(node, name: str, default, description: str = "", *, read_only: bool = False,
            int_range: tuple | None = None, float_range: tuple | None = None, constraints: str = ""):
    """Declare ``name`` on ``node`` with a descriptor; returns its (start-up) value."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    d = ParameterDescriptor(name=name, description=description, read_only=read_only,
                            additional_constraints=constraints)
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int(int_range[0]), to_value=int(int_range[1]), step=1)]
    if float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]), to_value=float(float_range[1]),
                                                     step=0.0)]
    return node.declare_parameter(name, default, d).value
