"""The local signals one generator's estimator and controller exchange (in-process form).

They are slotted (not frozen) dataclasses because 16 of each are made every 10 ms; treat them as
read-only.  These are the plain-Python counterparts of the ROS messages in ``msgs_schema``: a controller
or estimator core sees only these, for its own machine.

Phasors are in the GPS-synchronous network frame; V in pu, I (stator current into the network)
in pu on the 100 MVA system base.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .sixth_order import SIXTH_STATES


@dataclass(slots=True)
class LocalMeasurement:
    """One PMU frame at this generator's terminal bus.

    ``efd`` is the machine's own field voltage at the frame instant and ``efd_start`` the one at the
    start of the interval that ends here (just after the previous command took effect): local
    measurements the estimator uses; None where they are not measured (a law does not need them).
    """
    step: int
    t: float
    V: complex
    I: complex
    efd: float | None = None
    efd_start: float | None = None


@dataclass(frozen=True)
class LocalEstimate:
    """Sixth-order state estimate (names ``SIXTH_STATES``; omega in pu speed deviation).

    ``valid`` is False when the estimator has no trustworthy estimate (not initialized,
    diverged, or the frame was rejected repeatedly); controllers then fall back to the AVR.
    ``Tm`` is the estimated mechanical torque if the estimator augments it, else None.
    """
    step: int
    t: float
    x: np.ndarray
    valid: bool = True
    Tm: float | None = None

    def __getattr__(self, name):
        try:
            return self.x[SIXTH_STATES.index(name)]
        except ValueError:
            raise AttributeError(name) from None


@dataclass(slots=True)
class LocalCommand:
    """Excitation command: ``mode`` 'vss' (into the ST1A) or 'efd' (field voltage directly)."""
    step: int
    mode: str
    value: float
    law: str = ""
    fallback: bool = False
