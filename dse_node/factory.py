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


def make_estimator_for_context(ctx, model: str = "sixth", tuning: DSETuning | None = None):
    """The closed-loop hook: one estimator for generator ``ctx.gen`` from its own context.  ``model`` is a
    process model of the local UKF ('sixth', 'third') or the name of a plugin estimator (``lyapgrid.estimators``,
    returned contained: :class:`ContainedEstimator`)."""
    from .process_models import MODELS
    if model not in MODELS:
        return make_plugin_estimator(model, ctx, tuning=tuning)
    return make_estimator(ctx, model=model, tuning=tuning)


def make_bank(ctxs, model: str = "sixth", tuning: DSETuning | None = None, **kw):
    """A :class:`dse_node.bank.UKFBank` of one filter per context, each built exactly as
    :func:`make_estimator` builds it (``kw`` is passed to it: x0, x0_offset, ... apply to every member)."""
    from .bank import UKFBank
    return UKFBank([make_estimator(c, model=model, tuning=tuning, **kw) for c in ctxs])


def make_bank_for_contexts(ctxs, model: str = "sixth", tuning: DSETuning | None = None):
    """The in-process closed-loop hook: one bank holding every generator's own filter."""
    return make_bank(ctxs, model=model, tuning=tuning)


# ---------------------------------------------------------------------------- estimator plugins
def _check_estimator_factory(obj):
    return None if callable(obj) else f"entry point is a {type(obj).__name__}, not a callable factory(ctx, tuning=None)"


def plugin_estimators(include_broken=False) -> tuple:
    """The ``lyapgrid.estimators`` plugins (``msgs_schema.plugins.Plugin``), sorted by name (docs/plugins.md)."""
    from msgs_schema.plugins import ESTIMATOR_GROUP, discover

    from .process_models import MODELS
    ps = discover(ESTIMATOR_GROUP, check=_check_estimator_factory, reserved=tuple(MODELS) + ("true",))
    return ps if include_broken else tuple(p for p in ps if p.ok)


def estimator_names() -> tuple:
    """Built-in process models of the local UKF, then the plugin estimators."""
    from .process_models import MODELS
    return tuple(MODELS) + tuple(p.name for p in plugin_estimators())


class EstimatorPluginError(ValueError):
    pass


class ContainedEstimator:
    """A plugin estimator behind checks: ``update`` that raises or returns anything but a LocalEstimate with
    six finite states is answered with an invalid estimate (``valid=False``: the law falls back to its AVR,
    ``limits.estimate_problem``), the first failure reported on stderr naming the plugin."""

    def __init__(self, plugin, ctx, tuning=None):
        import inspect
        self.plugin, self.ctx, self.name = plugin, ctx, plugin.name
        try:
            self.inner = plugin.obj(ctx, tuning=tuning)
        except Exception as e:      # noqa: BLE001
            raise EstimatorPluginError(f"plugin estimator {plugin.label()} cannot be built for G{ctx.gen:02d}: "
                                       f"{type(e).__name__}: {e}") from None
        if not callable(getattr(self.inner, "update", None)):
            raise EstimatorPluginError(f"plugin estimator {plugin.label()}: its factory returned a "
                                       f"{type(self.inner).__name__} without update(meas, efd=...)")
        try:
            self._efd_start = "efd_start" in inspect.signature(self.inner.update).parameters
        except (TypeError, ValueError):
            self._efd_start = False
        self.n_errors = 0
        self.errors: list = []

    def __getattr__(self, k):
        return getattr(self.__dict__["inner"], k)

    def update(self, meas, efd=float("nan"), efd_start=None):
        from machine_models.signals import LocalEstimate
        try:
            est = (self.inner.update(meas, efd=efd, efd_start=efd_start) if self._efd_start
                   else self.inner.update(meas, efd=efd))
            why = None
            if not isinstance(est, LocalEstimate):
                why = f"returned a {type(est).__name__}, not a LocalEstimate"
            else:
                x = np.asarray(est.x, dtype=float)
                if x.shape != (6,):
                    why = f"returned states of shape {x.shape}, expected (6,)"
                elif not np.all(np.isfinite(x)):
                    why = "returned non-finite states"
        except Exception as e:      # noqa: BLE001
            why = f"raised {type(e).__name__}: {' '.join(str(e).split())}"
        if why is None:
            return est
        self.n_errors += 1
        reason = f"plugin estimator {self.plugin.label()} on G{self.ctx.gen:02d} {why}"
        if len(self.errors) < 20:
            self.errors.append((int(meas.step), reason))
        if self.n_errors == 1:
            import sys
            print(f"lyapgrid: {reason} at step {meas.step}; the estimate is marked invalid (the law falls back "
                  "to its AVR; further failures are counted)", file=sys.stderr, flush=True)
        return LocalEstimate(step=meas.step, t=meas.t, x=np.zeros(6), valid=False)


def make_plugin_estimator(name: str, ctx, tuning: DSETuning | None = None):
    """Plugin estimator ``name`` for ``ctx``'s generator, contained (:class:`ContainedEstimator`)."""
    p = next((p for p in plugin_estimators() if p.name == name), None)
    if p is None:
        bad = [q for q in plugin_estimators(include_broken=True) if q.name == name]
        why = f" (broken plugin of package {bad[0].package}: {bad[0].error})" if bad else ""
        raise EstimatorPluginError(f"unknown estimator {name!r}{why}; known: {', '.join(estimator_names())}")
    return ContainedEstimator(p, ctx, tuning=tuning)
