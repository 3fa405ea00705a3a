"""ST1A static exciter (A15)-(A16), NOTES 2.1: Tr dVr/dt = Vt - Vr, Efd = KA (Vref + Vss - Vr)."""
from __future__ import annotations

import numpy as np


def st1a_efd(ex, Vref, Vss, Vr):
    """Exciter output; clamped to [Efd_min, Efd_max] only if ``ex.limits`` is on."""
    efd = ex.KA * (Vref + Vss - Vr)
    if ex.limits:
        efd = np.clip(efd, ex.Efd_min, ex.Efd_max)
    return efd


def st1a_rhs(ex, Vt, Vr):
    """Voltage-transducer state derivative."""
    return (Vt - Vr) / ex.TR
