"""The conventional PSS baseline ("PSS+AVR", paper B.2-B.6).

The PSS is modelled as what it is in the field: an analog (or fast digital) device inside the
machine's own excitation system, continuous in time and fed by the rotor slip.  Its equations
are ``machine_models.pss`` and the plant integrates them.  The controller for a PSS machine
therefore commands mode ``'pss'``: "ST1A with its local PSS, no external Vss".

Why not a 100 Hz sampled PSS: the TF PSS has a high-frequency gain of
K (T11/T12)(T21/T22) = 281 pu Vss per pu slip; realized with a 10 ms zero-order hold in the
loop it destabilizes an 8 Hz exciter mode (closed-loop eigenvalue +1.87 +- j50 1/s measured with
the sampled-loop linearization), while the continuous PSS is stable.  See docs/controllers.md.
Machines without TF PSS data (G13-G16) run as AVR-only under "PSS", as in the TF case.
"""
from __future__ import annotations

from machine_models.signals import LocalCommand

from .base import ExcitationLaw


class PSSLaw(ExcitationLaw):
    name = "PSS"
    output = "pss"
    needs_estimate = False

    def step(self, meas, est):
        mode = "pss" if self.ctx.pss is not None else "vss"
        return LocalCommand(step=meas.step, mode=mode, value=0.0, law=self.name)

    def compute(self, meas, est):
        return 0.0
