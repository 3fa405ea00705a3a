"""The controller interface shared by every law, and the per-machine context it is built from."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from machine_models import MachineParams, PSSParams, ST1AParams, init_sixth_order
from machine_models.signals import LocalCommand, LocalEstimate, LocalMeasurement


@dataclass(frozen=True)
class LocalContext:
    """What one controller knows of its own machine, fixed at start-up.

    The operating point comes from the machine's own terminal phasors at the pre-disturbance
    equilibrium (V0, I0: the power flow, or the first PMU frames), never from the network.
    """
    gen: int
    machine: MachineParams      # scalar fields, system base
    exciter: ST1AParams
    Ts: float                   # exchange (sampling) interval, s
    V0: complex
    I0: complex
    pss: PSSParams | None = None

    @property
    def eq(self) -> dict:
        """Sixth-order equilibrium (delta0, E'd0, ..., Efd0, Id0, Iq0) from V0, I0 (NOTES 1.4)."""
        d = self.__dict__.get("_eq")
        if d is None:
            d = init_sixth_order(self.machine, self.V0, self.V0 * np.conj(self.I0))
            d = {k: (complex(v) if np.iscomplexobj(v) else float(v)) for k, v in d.items()}
            object.__setattr__(self, "_eq", d)
        return d

    @property
    def Vt0(self):
        return abs(self.V0)

    @property
    def Pe0(self):
        return float((self.V0 * np.conj(self.I0)).real)

    @property
    def Efd0(self):
        return self.eq["Efd"]

    @property
    def Vref(self):
        """ST1A reference that holds Efd0 at Vt0 (Vr0 = Vt0)."""
        return self.Vt0 + self.Efd0 / self.exciter.KA


class ExcitationLaw:
    """Base class: one generator's control law with explicit state.

    Subclasses set ``name``, ``output`` ('vss' or 'efd'), ``state_names`` and implement
    ``compute(meas, est) -> float``.  ``get_state``/``set_state`` expose the dynamic state as a
    flat float vector (used by the linearization, which perturbs it).
    """
    name = "base"
    output = "vss"
    state_names: tuple = ()

    def __init__(self, ctx: LocalContext):
        self.ctx = ctx
        self._z = np.zeros(len(self.state_names))

    def get_state(self) -> np.ndarray:
        return self._z.copy()

    def set_state(self, z):
        self._z = np.asarray(z, dtype=float).copy()

    def compute(self, meas: LocalMeasurement, est: LocalEstimate) -> float:
        raise NotImplementedError

    def step(self, meas: LocalMeasurement, est: LocalEstimate) -> LocalCommand:
        return LocalCommand(step=meas.step, mode=self.output, value=float(self.compute(meas, est)), law=self.name)


class AVRLaw(ExcitationLaw):
    """ST1A alone: no supplementary signal (Vss = 0)."""
    name = "AVR"
    output = "vss"

    def compute(self, meas, est):
        return 0.0
