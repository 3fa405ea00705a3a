"""Speed-input PSS (B.2)-(B.6), NOTES 2.3: washout and two lead-lags, per-unit slip input.

Vss = K sTw/(1+sTw) (1+sT11)/(1+sT12) (1+sT21)/(1+sT22) s_in.  States (ps1, ps2, ps3).
"""
from __future__ import annotations

import numpy as np

PSS_STATES = ("pss_washout", "pss_leadlag1", "pss_leadlag2")


def _signals(pp, s_in, ps1, ps2, ps3):
    p1 = pp.K * s_in - ps1                       # washout output
    p2 = p1 - ps2
    y1 = p1 + (pp.T11 - pp.T12) * p2 / pp.T12   # first lead-lag output
    p3 = y1 - ps3
    vss = y1 + (pp.T21 - pp.T22) * p3 / pp.T22  # second lead-lag output
    return p1, p2, p3, vss


def pss_rhs(pp, s_in, ps1, ps2, ps3):
    p1, p2, p3, _ = _signals(pp, s_in, ps1, ps2, ps3)
    return p1 / pp.Tw, p2 / pp.T12, p3 / pp.T22


def pss_output(pp, s_in, ps1, ps2, ps3):
    vss = _signals(pp, s_in, ps1, ps2, ps3)[3]
    if pp.limits:
        vss = np.clip(vss, pp.Vs_min, pp.Vs_max)
    return vss
