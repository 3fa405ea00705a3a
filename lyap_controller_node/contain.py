"""Containment of a plugin law (docs/plugins.md "Containment").

:class:`ContainedLaw` wraps a law from another package.  Each step it calls the law's ``step`` and
checks what came back; if the law raised, returned something that is not a ``LocalCommand`` with a
finite float value in an allowed mode, left a state vector of the wrong length, or took longer than
its budget (CPU time of the step's thread, ``time.thread_time``: a law that needs more CPU than the
exchange interval ``ctx.Ts`` cannot keep up in real time; CPU rather than wall time so that a loaded
machine does not make a run's result depend on its load; ``LYAPGRID_PLUGIN_BUDGET_MS`` overrides it), the generator gets its AVR for that step
(mode 'vss', value 0, ``fallback=True``) as for any failed law, the law's state is put back to what it
was before the step, and the failure is recorded (``errors``, ``last_fallback_reason``) and reported
once per generator on stderr, naming the plugin and its package.  The run goes on; the next step
calls the law again (a law that failed once may recover, e.g. after a bad estimate).

A law that cannot even be built (its constructor raises) is refused with
:class:`PluginLawError`, naming the plugin: ``make_law`` callers treat it as any bad controller name.
"""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

from machine_models.signals import LocalCommand

from .registry import UnknownControllerError

MAX_KEPT_ERRORS = 20


class _PluginOutput(Exception):
    """What a plugin's compute returned is not one finite number."""


class PluginLawError(UnknownControllerError):
    """A plugin law that cannot be built for a generator."""


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split()) or '(no message)'}"[:300]


def budget_s(ctx) -> float:
    v = os.environ.get("LYAPGRID_PLUGIN_BUDGET_MS")
    if v:
        try:
            ms = float(v)
            if math.isfinite(ms) and ms > 0:
                return ms / 1000.0
        except ValueError:
            pass
    return float(ctx.Ts)


def _stderr_report(text):
    print(text, file=sys.stderr, flush=True)


class ContainedLaw:
    """A plugin law behind checks; otherwise it is the law (attributes are the wrapped law's)."""

    report = staticmethod(_stderr_report)        # replaced by the ROS node (its logger + an event)

    def __init__(self, plugin, ctx, **options):
        self.plugin = plugin
        self.name = plugin.name
        self.ctx = ctx
        try:
            self.inner = plugin.obj(ctx, **options)
        except Exception as e:      # noqa: BLE001
            raise PluginLawError(f"plugin law {plugin.label()} cannot be built for G{ctx.gen:02d}: "
                                 f"{_one_line(e)}") from None
        self.inner.name = plugin.name         # its commands carry the name (and code) it is known by
        compute = self.inner.compute          # what compute returns is checked where it is returned

        def checked_compute(meas, est, _compute=compute):
            v = _compute(meas, est)
            shape = np.shape(v)
            if shape != ():
                raise _PluginOutput(f"compute returned a value of shape {shape}, expected one float")
            try:
                f = float(v)
            except (TypeError, ValueError):
                raise _PluginOutput(f"compute returned a {type(v).__name__}, not a number") from None
            if not math.isfinite(f):
                raise _PluginOutput(f"compute returned a non-finite command ({f!r})")
            return f
        self.inner.compute = checked_compute
        self.budget_s = budget_s(ctx)
        self.errors: list = []                # (step, reason), the first MAX_KEPT_ERRORS
        self.n_errors = 0
        self.last_fallback_reason = None

    def __getattr__(self, k):                 # state_names, output, get_state, set_state, freeze, ...
        return getattr(self.__dict__["inner"], k)

    def _check(self, cmd, n_state):
        if not isinstance(cmd, LocalCommand):
            return f"returned a {type(cmd).__name__}, not a LocalCommand"
        if cmd.mode not in ("vss", "efd"):
            return f"returned mode {cmd.mode!r}; a plugin law commands 'vss' or 'efd'"
        v = cmd.value
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.floating, np.integer)):
            return f"returned a value of type {type(v).__name__} (shape {np.shape(v)}), not one float"
        if not math.isfinite(float(v)):
            return f"returned a non-finite command ({float(v)!r})"
        n = len(np.asarray(self.inner.get_state()).reshape(-1))
        if n != n_state:
            return f"left a state vector of {n} entries, expected {n_state}"
        return None

    def step(self, meas, est):
        inner = self.inner
        z0 = inner.get_state()
        t0 = time.thread_time()
        try:
            cmd = inner.step(meas, est)
            why = None
        except _PluginOutput as e:
            cmd, why = None, str(e)
        except Exception as e:      # noqa: BLE001 - contained: any error of the plugin
            cmd, why = None, f"raised {_one_line(e)}"
        dt = time.thread_time() - t0
        if why is None:
            why = self._check(cmd, len(z0))
        if why is None and dt > self.budget_s:
            why = f"took {dt * 1e3:.1f} ms of CPU, longer than its budget of {self.budget_s * 1e3:.1f} ms for the step"
        if why is None:
            if cmd.fallback:              # the law's own fallback (bad frame, invalid estimate)
                self.last_fallback_reason = getattr(inner, "last_fallback_reason", None)
            else:
                self.last_fallback_reason = None
            if cmd.law != self.name or not isinstance(cmd.value, float):
                cmd = LocalCommand(step=cmd.step, mode=cmd.mode, value=float(cmd.value), law=self.name,
                                   fallback=cmd.fallback)
            return cmd
        step = meas.step if meas is not None else -1
        try:
            inner.set_state(z0)
        except Exception:           # noqa: BLE001
            pass
        inner._recover = True         # re-seed its filters on the next good step (ExcitationLaw.step)
        reason = f"plugin law {self.plugin.label()} on G{self.ctx.gen:02d} {why}"
        self.last_fallback_reason = reason
        self.n_errors += 1
        if len(self.errors) < MAX_KEPT_ERRORS:
            self.errors.append((int(step), reason))
        if self.n_errors == 1:
            self.report(f"lyapgrid: {reason} at step {step}; G{self.ctx.gen:02d} falls back to its AVR "
                        "for that step (further failures are counted)")
        return LocalCommand(step=step, mode="vss", value=0.0, law=self.name, fallback=True)

    def error_summary(self) -> dict:
        return {"gen": self.ctx.gen, "controller": self.name, "package": self.plugin.package,
                "n_errors": self.n_errors, "first": self.errors[0][1] if self.errors else None,
                "first_step": self.errors[0][0] if self.errors else None}
