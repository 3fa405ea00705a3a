"""Equations of one generator (machine, exciter, governor, PSS) shared by the simulator,
the estimator and the controllers.

Everything here is plain numpy and works equally on scalars (one machine, as the
decentralized estimator and controller use it) and on arrays (all 16 machines at once,
as the simulator uses it): parameters are frozen dataclasses whose fields may be floats
or equal-length arrays (see :func:`stack`).

Units: per unit on the 100 MVA system base (machine data are converted once, in
:func:`MachineParams.from_machine_base`), time in s, angles in rad, speed as the per-unit
deviation ``omega = (w - w_s)/w_s``.  See docs/models.md.
"""
from .params import (MachineParams, ST1AParams, TGOV1Params, PSSParams, stack, OMEGA_S, F_NOMINAL,
                     wrap_angle)
from .sixth_order import (SIXTH_STATES, subtransient_emf, stator_currents_from_v, sixth_order_rhs,
                          init_sixth_order, terminal_current, field_current)
from .third_order import THIRD_STATES, third_order_rhs, init_third_order, third_order_currents
from .exciter import (st1a_efd, st1a_rhs, st1a_ceiling, st1a_direct_efd, st1a_output_limit, st1a_regulator_input,
                      st1a_regulator_output, st1a_va_rhs, exciter_label, EXCITER_MODELS)
from .governor import tgov1_rhs
from .pss import PSS_STATES, pss_rhs, pss_output

__all__ = [n for n in dir() if not n.startswith("_")]
