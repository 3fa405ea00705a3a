"""TGOV1 governor (A17)-(A18), NOTES 2.2 [choice]: data are typical values, not benchmark data.

T_CH dTm/dt = -Tm + P_SV ;  T_SV dP_SV/dt = -P_SV + P_C - omega / R   (omega in pu slip)
"""
from __future__ import annotations


def tgov1_rhs(gov, omega, Tm, Psv, Pc):
    dTm = (Psv - Tm) / gov.TCH
    dPsv = (Pc - omega / gov.R - Psv) / gov.TSV
    return dTm, dPsv
