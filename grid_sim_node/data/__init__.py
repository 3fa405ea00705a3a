"""Load the project's IEEE 68-bus data file (``ieee68_tf.json``, built by build_ieee68.py)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from machine_models import MachineParams, PSSParams, ST1AParams, stack

DATA_FILE = Path(__file__).with_name("ieee68_tf.json")

AREAS = {"NETS": tuple(range(1, 10)), "NYPS": (10, 11, 12, 13), "AREA3": (14,), "AREA4": (15,), "AREA5": (16,)}


def area_of(gen: int) -> str:
    for name, gens in AREAS.items():
        if gen in gens:
            return name
    raise ValueError(f"no generator G{gen}")


@dataclass(frozen=True)
class GridData:
    """Static benchmark data: buses (TF numbering), branches (one per circuit), machines (system base)."""
    raw: dict
    bus_numbers: np.ndarray     # (68,) TF bus numbers in file order
    machines: tuple             # MachineParams per generator, system base
    machine_stack: MachineParams
    gen_bus: np.ndarray         # bus number of G1..G16
    st1a: ST1AParams
    pss: dict                   # gen -> PSSParams (TF data, G1..G12)
    base_mva: float
    freq_hz: float

    @property
    def n_bus(self):
        return len(self.bus_numbers)

    @property
    def n_gen(self):
        return len(self.machines)

    def bus_index(self, bus: int) -> int:
        idx = np.nonzero(self.bus_numbers == bus)[0]
        if len(idx) == 0:
            raise ValueError(f"bus {bus} does not exist (valid: 1..{self.bus_numbers.max()})")
        return int(idx[0])

    def branches_between(self, a: int, b: int):
        """Branch records connecting buses a and b (either orientation), in circuit order."""
        return [br for br in self.raw["branches"] if {br["from"], br["to"]} == {a, b}]


@lru_cache(maxsize=1)
def load_grid(path: str | None = None) -> GridData:
    raw = json.loads(Path(path or DATA_FILE).read_text())
    base = raw["base_mva"]
    machines = tuple(MachineParams.from_machine_base(m, base) for m in raw["machines"])
    st = raw["st1a"]
    pss = {}
    for rec in raw["pss"]:
        pss[rec["gen"]] = PSSParams(K=rec["K"], Tw=rec["Tw"], T11=rec["T1"], T12=rec["T2"],
                                    T21=rec["T3"], T22=rec["T4"], Vs_max=rec["Vs_max"], Vs_min=rec["Vs_min"])
    return GridData(raw=raw, bus_numbers=np.array([b["bus"] for b in raw["buses"]]),
                    machines=machines, machine_stack=stack(list(machines)),
                    gen_bus=np.array([m.bus for m in machines]),
                    st1a=ST1AParams(KA=st["KA"], TR=st["TR"], VRMAX=st["VRMAX"], VRMIN=st["VRMIN"], TA=st.get("TA", 0.0)),
                    pss=pss, base_mva=base, freq_hz=raw["freq_hz"])
