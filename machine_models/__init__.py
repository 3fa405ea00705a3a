"""Equations of one generator (machine, exciter, governor, PSS) shared by the simulator,
the estimator and the controllers: their only executable form (docs/equations.md).

Each device family is a compiled scalar function (numba, ``machine_models._jit``) of one machine's
coefficient vector, its states and its inputs, returning derivatives and algebraic outputs:
``sixth_order`` with the stator/network interface ``emf``, ``stator``, ``norton``, ``terminal_voltage``
and ``ifd`` (Model 2.2), ``third_order`` with ``stator3`` (flux decay), ``st1a``, ``tgov1``, ``pss``.
The same source runs on numpy arrays for the readable entry points below, which take parameter
dataclasses whose fields may be floats (one machine) or equal-length arrays (a stack, see :func:`stack`).

Units: per unit on the 100 MVA system base (machine data are converted once, in
:func:`MachineParams.from_machine_base`), time in s, angles in rad, speed as the per-unit
deviation ``omega = (w - w_s)/w_s``.  See docs/models.md.
"""
from .params import (MachineParams, ST1AParams, TGOV1Params, PSSParams, stack, OMEGA_S, F_NOMINAL,
                     wrap_angle)
from .sixth_order import (SIXTH_STATES, subtransient_emf, stator_currents_from_v, sixth_order_rhs,
                          init_sixth_order, terminal_current, field_current, emf_network)
from .third_order import THIRD_STATES, third_order_rhs, init_third_order, third_order_currents
from .exciter import (st1a_efd, st1a_rhs, st1a_ceiling, st1a_direct_efd, st1a_output_limit, st1a_regulator_input,
                      st1a_regulator_output, st1a_va_rhs, exciter_label, EXCITER_MODELS)
from .governor import tgov1_rhs
from .pss import PSS_STATES, pss_rhs, pss_output

__all__ = [n for n in dir() if not n.startswith("_")]
