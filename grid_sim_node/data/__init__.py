"""Case data: the IEEE 68-bus data file (``ieee68_tf.json``, built by build_ieee68.py) and the PSS/E
cases (``cases.py``: the shipped ones, or a user's raw + dyr pair), all as one ``GridData``."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from machine_models import MachineParams, PSSParams, ST1AParams, TGOV1Params, stack

from .psse import CaseError  # noqa: F401  (re-exported: the error of every case reader)

DATA_FILE = Path(__file__).with_name("ieee68_tf.json")

AREAS = {"NETS": tuple(range(1, 10)), "NYPS": (10, 11, 12, 13), "AREA3": (14,), "AREA4": (15,), "AREA5": (16,)}


def area_of(gen: int) -> str:
    for name, gens in AREAS.items():
        if gen in gens:
            return name
    raise ValueError(f"no generator G{gen}")


@dataclass(frozen=True)
class GridData:
    """Static case data: buses (file numbering), branches (one per circuit), machines (system base).

    The 68-bus file and an imported PSS/E case (``load_case``) give the same object; the fields after
    ``freq_hz`` default to the 68-bus reading (one ST1A for all, no governor data, no classical machine)."""
    raw: dict
    bus_numbers: np.ndarray     # (n_bus,) bus numbers in file order
    machines: tuple             # MachineParams per generator, system base
    machine_stack: MachineParams
    gen_bus: np.ndarray         # bus number of G1..Gn
    st1a: ST1AParams            # exciter data; per-machine arrays when the machines differ
    pss: dict                   # gen -> PSSParams (machines with PSS data)
    base_mva: float
    freq_hz: float
    name: str = "ieee68"
    exciter_gens: tuple = ()    # machines with an exciter (the controllable ones); () = all
    governors: dict = field(default_factory=dict)   # gen -> TGOV1Params from the case data (system base)
    classical: tuple = ()       # GENCLS machines (no excitation dynamics)
    areas: dict = field(default_factory=dict)       # area name -> generators
    mapping: tuple = ()         # how the source's models were read (psse_case), one dict per note

    @property
    def n_bus(self):
        return len(self.bus_numbers)

    @property
    def n_gen(self):
        return len(self.machines)

    @property
    def controllable(self) -> tuple:
        """Generators with an exciter (the ones an estimator and a controller can serve)."""
        return self.exciter_gens or tuple(range(1, self.n_gen + 1))

    @property
    def uncontrolled(self) -> tuple:
        """The other machines (classical, or without an exciter record): on their AVR, no estimator, no law."""
        ctl = set(self.controllable)
        return tuple(g for g in range(1, self.n_gen + 1) if g not in ctl)

    @property
    def slack_buses(self) -> tuple:
        return tuple(b["bus"] for b in self.raw["buses"] if b["type"] == "slack")

    @cached_property
    def _bus_lookup(self) -> dict:
        return {int(b): k for k, b in enumerate(self.bus_numbers)}

    def bus_index(self, bus: int) -> int:
        try:
            return self._bus_lookup[int(bus)]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"bus {bus} does not exist (the {self.name} case has {self.n_bus} buses, "
                             f"numbers {int(self.bus_numbers.min())}..{int(self.bus_numbers.max())})") from None

    def branches_between(self, a: int, b: int):
        """Branch records connecting buses a and b (either orientation), in circuit order."""
        return [br for br in self.raw["branches"] if {br["from"], br["to"]} == {a, b}]

    def area_of(self, gen: int) -> str:
        for name, gens in (self.areas or AREAS).items():
            if gen in gens:
                return name
        raise ValueError(f"no generator G{gen}")


def _limit(v, sign):
    return sign * np.inf if v is None else float(v)


def _st1a(rec: dict) -> ST1AParams:
    return ST1AParams(KA=rec["KA"], TR=rec["TR"], VRMAX=rec["VRMAX"], VRMIN=rec["VRMIN"], TA=rec.get("TA", 0.0),
                      KC=rec.get("KC", 0.0), VIMAX=_limit(rec.get("VIMAX"), 1), VIMIN=_limit(rec.get("VIMIN"), -1),
                      VAMAX=_limit(rec.get("VAMAX"), 1), VAMIN=_limit(rec.get("VAMIN"), -1))


def held_exciter(like: ST1AParams) -> ST1AParams:
    """The exciter of a machine without an exciter record: its field voltage held at the initial value
    (PSS/E runs such a machine with constant Efd).  The transducer never moves (TR = inf, so 1/TR = 0
    and Vr stays at Vt0) and no limit applies, so Efd = KA (Vref - Vt0) = Efd0 whatever the network
    does (the AVR reference Vref = Vt0 + Efd0/KA; such a machine gets no law, docs/cases.md)."""
    inf = float("inf")
    return ST1AParams(KA=like.KA, TR=inf, VRMAX=inf, VRMIN=-inf, KC=0.0, VIMAX=inf, VIMIN=-inf, TA=0.0,
                      VAMAX=inf, VAMIN=-inf)


def grid_from_case(raw: dict) -> GridData:
    """GridData of a case dict (the ``ieee68_tf.json`` schema; format_version 2 adds per-machine
    exciters and governors, classical machines, the mapping report)."""
    base = raw["base_mva"]
    machines = tuple(MachineParams.from_machine_base(m, base) for m in raw["machines"])
    n = len(machines)
    default = _st1a(raw["st1a"])
    if "exciters" in raw:
        per = {e["gen"]: _st1a(e) for e in raw["exciters"]}
        exciter_gens = tuple(sorted(per))
        if len({tuple(vars(p).items()) for p in per.values()}) <= 1 and len(per) == n:
            st1a = next(iter(per.values())) if per else default
        else:
            held = held_exciter(default)
            st1a = stack([per.get(g, held) for g in range(1, n + 1)])
    else:
        st1a, exciter_gens = default, tuple(range(1, n + 1))
    pss = {}
    for rec in raw["pss"]:
        pss[rec["gen"]] = PSSParams(K=rec["K"], Tw=rec["Tw"], T11=rec["T1"], T12=rec["T2"],
                                    T21=rec["T3"], T22=rec["T4"], Vs_max=rec["Vs_max"], Vs_min=rec["Vs_min"])
    governors = {g["gen"]: TGOV1Params(R=g["R"], TSV=g["TSV"], TCH=g["TCH"]) for g in raw.get("governors", [])}
    areas = {k: tuple(v) for k, v in raw.get("areas", {}).items()}
    return GridData(raw=raw, bus_numbers=np.array([b["bus"] for b in raw["buses"]]),
                    machines=machines, machine_stack=stack(list(machines)),
                    gen_bus=np.array([m.bus for m in machines]), st1a=st1a,
                    pss=pss, base_mva=base, freq_hz=raw["freq_hz"], name=raw.get("name", "ieee68"),
                    exciter_gens=exciter_gens, governors=governors,
                    classical=tuple(m["gen"] for m in raw["machines"] if m.get("classical")),
                    areas=areas, mapping=tuple(raw.get("mapping", ())))


@lru_cache(maxsize=1)
def load_grid(path: str | None = None) -> GridData:
    """The 68-bus data file (or another file in its JSON schema)."""
    raw = json.loads(Path(path or DATA_FILE).read_text())
    raw.setdefault("name", "ieee68")
    return grid_from_case(raw)


def load_case(case: str = "ieee68", dyr: str | None = None) -> GridData:
    """A case by shipped name (``SHIPPED_CASES``: ieee68 and the PSS/E cases) or a user's raw + dyr pair.

    ``case`` may also be a path to a JSON file in the ``ieee68_tf.json`` schema.  Bad files raise
    :class:`CaseError` with a one-line message naming the file and line."""
    from .cases import resolve_case
    return resolve_case(case, dyr)


def machine_span(gens) -> str:
    """Machine numbers for a message: '1..16' when contiguous, else the first ones."""
    gens = sorted(gens)
    if gens and gens == list(range(gens[0], gens[-1] + 1)):
        return f"{gens[0]}..{gens[-1]}"
    return ", ".join(map(str, gens[:8])) + (" ..." if len(gens) > 8 else "")


def imported_case(case: str | None = "ieee68", dyr: str | None = None) -> GridData | None:
    """The grid of ``case``/``dyr`` when it is another one than the 68-bus data file, else None: the
    default every constructor (``Simulation``, ``closed_loop_modes``) loads by itself."""
    if not dyr and (case or "ieee68") == "ieee68":
        return None
    return load_case(case, dyr)
