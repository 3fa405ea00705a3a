"""Construction API of the local estimator.

``make_estimator(ctx_or_params, model="sixth", tuning=DSETuning(), x0=None, ...)`` returns a fully
configured :class:`dse_node.ukf.LocalUKF`.  ``make_estimator_for_context(ctx, model="sixth")`` is the
hook the in-process closed loop (``lyapgrid.closed_loop``) and the ROS node use.

Initialization [choice]: from the power flow, i.e. the context's own pre-disturbance terminal
phasors V0, I0 (``ctx.eq``, NOTES 1.4): an exact equilibrium of the sixth-order model, or the
third-order equilibrium with x'q := x'd.  With bare ``MachineParams`` give ``V0`` and ``I0`` (e.g. the
first PMU frame).  ``x0`` overrides the initial state (an offset start), in the model's own state
order (``model.state_names``); ``x0_offset`` adds to the power-flow state.
"""
from __future__ import annotations

import numpy as np

from machine_models import MachineParams

from .process_models import make_model
from .tuning import DSETuning
from .ukf import LocalUKF


class _Ctx:
    """Minimal stand-in for ``LocalContext`` when only machine parameters and V0, I0 are known."""

    def __init__(self, machine, V0, I0, Ts, gen):
        from machine_models import init_sixth_order
        self.machine, self.V0, self.I0, self.Ts, self.gen = machine, complex(V0), complex(I0), Ts, gen
        d = init_sixth_order(machine, self.V0, self.V0 * np.conj(self.I0))
        self.eq = {k: (complex(v) if np.iscomplexobj(v) else float(v)) for k, v in d.items()}


def make_estimator(ctx_or_params, model: str = "sixth", tuning: DSETuning | None = None, x0=None,
                   x0_offset=None, V0=None, I0=None, Ts: float | None = None) -> LocalUKF:
    tuning = tuning or DSETuning()
    if isinstance(ctx_or_params, MachineParams):
        if V0 is None or I0 is None:
            raise ValueError("make_estimator with MachineParams needs V0 and I0 (the operating point)")
        ctx = _Ctx(ctx_or_params, V0, I0, Ts if Ts is not None else 0.01, ctx_or_params.gen)
    else:
        ctx = ctx_or_params
        if V0 is not None or I0 is not None:
            ctx = _Ctx(ctx.machine, V0 if V0 is not None else ctx.V0, I0 if I0 is not None else ctx.I0,
                       ctx.Ts, ctx.gen)
    p = ctx.machine
    m = make_model(model, p)
    x_init = m.init(ctx)
    if x0 is not None:
        x_init = np.asarray(x0, dtype=float)
    if x0_offset is not None:
        x_init = x_init + np.asarray(x0_offset, dtype=float)
    est = LocalUKF(m, tuning, x_init, Ts if Ts is not None else ctx.Ts, gen=int(ctx.gen))
    est.efd_last = float(ctx.eq["Efd"])
    return est


def make_estimator_for_context(ctx, model: str = "sixth", tuning: DSETuning | None = None) -> LocalUKF:
    """The closed-loop hook: one estimator for generator ``ctx.gen`` from its own context."""
    return make_estimator(ctx, model=model, tuning=tuning)


def make_bank(ctxs, model: str = "sixth", tuning: DSETuning | None = None, **kw):
    """A :class:`dse_node.bank.UKFBank` of one filter per context, each built exactly as
    :func:`make_estimator` builds it (``kw`` is passed to it: x0, x0_offset, ... apply to every member)."""
    from .bank import UKFBank
    return UKFBank([make_estimator(c, model=model, tuning=tuning, **kw) for c in ctxs])


def make_bank_for_contexts(ctxs, model: str = "sixth", tuning: DSETuning | None = None):
    """The in-process closed-loop hook: one bank holding every generator's own filter."""
    return make_bank(ctxs, model=model, tuning=tuning)
