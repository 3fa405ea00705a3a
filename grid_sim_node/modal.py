"""Small-signal (modal) analysis of a linear(ized) system with named states.  Pure numpy.

Input: a square matrix and its state names (``"omega_G13"``, ``"ps1_G02"``, ``"x_LYPF2_G05"`` ...:
the machine is the trailing ``_G<nn>``).  The matrix is either

* a continuous state matrix ``A`` (``dx/dt = A x``), eigenvalues ``lambda`` directly, or
* the Jacobian ``dF/dz`` of a one-step map ``z_{k+1} = F(z_k)`` over an interval ``T`` (pass
  ``step=T``): eigenvalues ``mu`` and continuous equivalents ``lambda = log(mu)/T``.  For a smooth
  system ``F = exp(A T)`` has the eigenvectors of ``A``, so participation factors and mode shapes are
  the same.  A real negative ``mu`` has no continuous equivalent below the Nyquist rate ``pi/T``;
  it is reported with ``Im lambda = pi/T`` and flagged ``aliased``; ``mu = 0`` gives ``-inf``.

For each eigenvalue: frequency ``f = Im(lambda)/(2 pi)`` (Hz), damping ``zeta = -Re/|lambda|`` (%),
right eigenvector ``phi``, left eigenvector ``psi`` (rows of ``Phi^-1``), participation factors
``p_k = phi_k psi_k`` and normalized ``NPF_k = |p_k| / max_k |p_k|`` (NOTES 6.1), the speed mode
shape (omega components of ``phi`` normalized to the largest, rotated to be real positive there).

Zero eigenvalues: absolute rotor angles enter the network only through differences, so a
linearization at an equilibrium has an eigenvalue at (numerically near) zero whose right eigenvector
is a common angle shift.  It is detected by that eigenvector (not by its magnitude alone), reported in
``ModalResult.zero_modes`` and never counted as a mode.

Inter-area identification [choice, NOTES 6.1]: an oscillatory mode is *electromechanical* when the
delta/omega states carry at least ``em_share`` of its total participation and its largest NPF is a
delta/omega state; it is *inter-area* when in addition its frequency is inside ``band`` and whole
areas swing against each other: the speed mode shape (normalized to the largest machine entry,
projected on that entry's phase) averaged over each area with inertia weights (the area's centre of
inertia) is >= ``area_significant`` in at least one area and <= -``area_significant`` in another.
Local modes (machines of one area against each other) leave every area COI nearly still (< 0.1 in
this system) and are not counted, even when the machines involved belong to different areas.
The groups reported are the areas on each side and their machines with |shape| >= ``significant``
on that side.  Areas: NETS G1-G9, NYPS G10-G13, and the equivalents G14, G15, G16.

A case without areas of its own (fewer than two; ``areas="coherency"``) gets them from its slow modes
[choice, docs/cases.md]: the k electromechanical modes inside ``band`` give every machine a row of k
in-phase speed-shape components (each mode normalized to its largest machine entry), and machines whose
rows are close swing together (slow coherency).  The rows are grouped by k-means (deterministic: the
first centre is the machine of largest inertia, each further one the machine farthest from the centres so
far, then Lloyd iterations) into 2 .. min(k + 1, ceil(sqrt(n_gen / 2))) areas, the count with the best mean
silhouette (how much closer each machine is to its own group than to the next), named C1, C2, ... in the order of their lowest machine
number; ``ModalResult.meta["areas"]`` and ``["areas_from"]`` say which areas were used and how.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

AREAS: dict[str, tuple[int, ...]] = {
    "NETS": tuple(range(1, 10)),
    "NYPS": (10, 11, 12, 13),
    "G14": (14,),
    "G15": (15,),
    "G16": (16,),
}
_AREA_OF = {g: a for a, gs in AREAS.items() for g in gs}
_GEN_RE = re.compile(r"^(?P<state>.+)_G(?P<gen>\d+)$")
EM_STATES = ("delta", "omega")


def area_of(gen: int, areas=None) -> str:
    if areas is None:
        return _AREA_OF.get(int(gen), f"G{gen}")
    for a, gs in areas.items():
        if int(gen) in gs:
            return a
    return f"G{gen}"


def split_name(name: str):
    """``"omega_G13"`` -> ("omega", 13); names without a machine suffix -> (name, None)."""
    m = _GEN_RE.match(name)
    if not m:
        return name, None
    return m.group("state"), int(m.group("gen"))


def pretty_state(name: str) -> str:
    """Table II style: omega_G15 -> w15, delta_G13 -> d13, Eq_G01 -> E'q1, other_G05 -> other5."""
    s, g = split_name(name)
    short = {"omega": "w", "delta": "d", "Ed": "E'd", "Eq": "E'q", "psi1d": "psi1d", "psi2q": "psi2q"}
    return f"{short.get(s, s)}{g}" if g is not None else s


@dataclass
class Mode:
    index: int                       # position in ModalResult.eigenvalues
    eigenvalue: complex              # continuous-equivalent lambda (1/s)
    freq_hz: float
    damping_pct: float
    npf: np.ndarray                  # normalized participation factors (per state)
    participation: np.ndarray        # complex p_k = phi_k psi_k
    right: np.ndarray
    left: np.ndarray
    em_share: float                  # share of |p| on delta/omega states
    electromechanical: bool
    speed_shape: dict                # gen -> complex (normalized, largest = 1)
    groups: list                     # [[gens], [gens]] swinging against each other (significant only)
    group_areas: list                # [[areas], [areas]]
    inter_area: bool
    area_shape: dict = field(default_factory=dict)   # area -> inertia-weighted in-phase speed share
    mu: complex | None = None        # step-map eigenvalue (None for a continuous matrix)
    aliased: bool = False
    state_names: tuple = ()

    def top(self, k=5):
        """Largest ``k`` NPFs as (state name, NPF), descending."""
        order = np.argsort(-self.npf)[:k]
        return [(self.state_names[i], float(self.npf[i])) for i in order]

    @property
    def unstable(self):
        return self.eigenvalue.real > 0

    def to_dict(self, k_top=5):
        return {
            "freq_hz": self.freq_hz, "damping_pct": self.damping_pct,
            "eigenvalue": [float(self.eigenvalue.real), float(self.eigenvalue.imag)],
            "inter_area": bool(self.inter_area), "groups": self.groups, "group_areas": self.group_areas,
            "area_shape": self.area_shape,
            "electromechanical": bool(self.electromechanical), "em_share": self.em_share,
            "top_npf": [[n, v] for n, v in self.top(k_top)],
            "speed_shape": {f"G{g:02d}": [abs(v), float(np.degrees(np.angle(v)))] for g, v in self.speed_shape.items()},
            **({"mu": [float(self.mu.real), float(self.mu.imag)]} if self.mu is not None else {}),
        }


@dataclass
class ModalResult:
    eigenvalues: np.ndarray          # continuous-equivalent lambdas, all states
    mu: np.ndarray | None            # step-map eigenvalues (None for a continuous matrix)
    right: np.ndarray                # Phi (columns)
    left: np.ndarray                 # Psi = Phi^-1 (rows)
    state_names: tuple
    modes: list                      # oscillatory modes (Im lambda > 0), ascending frequency
    zero_modes: list                 # dicts: the angle-reference eigenvalue(s), excluded from modes
    band: tuple
    step: float | None = None
    meta: dict = field(default_factory=dict)

    # ---------------------------------------------------------------- selections
    def oscillatory_modes(self, fmin=0.1, fmax=2.0):
        return [m for m in self.modes if fmin <= m.freq_hz <= fmax]

    def inter_area_modes(self):
        return [m for m in self.modes if m.inter_area]

    def unstable_counts(self):
        """Numbers of eigenvalues with Re > 0 (zero modes excluded): all, oscillatory pairs, real,
        and oscillatory in 0.1-2 Hz."""
        zero = {z["index"] for z in self.zero_modes}
        lam = self.eigenvalues
        idx = [i for i in range(len(lam)) if i not in zero and lam[i].real > 0]
        osc = [i for i in idx if lam[i].imag > 1e-9]
        real = [i for i in idx if abs(lam[i].imag) <= 1e-9]
        em = [m for m in self.modes if m.unstable and 0.1 <= m.freq_hz <= 2.0]
        return {"unstable_eigenvalues": len(idx), "unstable_oscillatory_pairs": len(osc),
                "unstable_real": len(real), "unstable_modes_0p1_2hz": len(em),
                "unstable_inter_area": sum(1 for m in self.inter_area_modes() if m.unstable)}

    def least_damped(self, n=5, fmin=0.1, fmax=2.0):
        return sorted(self.oscillatory_modes(fmin, fmax), key=lambda m: m.damping_pct)[:n]

    # ---------------------------------------------------------------- tables
    def table_rows(self, k_top=5):
        """Table I/II rows for the inter-area modes: mode number (ascending frequency), damping %,
        frequency Hz, eigenvalue, groups, and the top-k NPFs in paper notation."""
        rows = []
        for j, m in enumerate(self.inter_area_modes(), 1):
            rows.append({"mode": j, "damping_pct": m.damping_pct, "freq_hz": m.freq_hz,
                         "eigenvalue": [float(m.eigenvalue.real), float(m.eigenvalue.imag)],
                         "groups": m.groups, "group_areas": m.group_areas,
                         "top_npf": [(n, v) for n, v in m.top(k_top)],
                         "top_npf_short": [(pretty_state(n), round(v, 2)) for n, v in m.top(k_top)]})
        return rows

    def format_table1(self, label="this model"):
        rows = self.table_rows()
        cells = "  ".join(f"{r['damping_pct']:7.2f}/{r['freq_hz']:.3f}" for r in rows)
        return f"{label:<12s} {cells}"

    def format_tables(self, k_top=5):
        out = ["Table I form: inter-area modes, damping (%) / frequency (Hz)",
               "  mode  damping%   f(Hz)     lambda (1/s)          swinging groups"]
        for r in self.table_rows(k_top):
            g = " vs ".join("+".join(a) + " (" + ",".join(f"G{x}" for x in gs) + ")"
                            for a, gs in zip(r["group_areas"], r["groups"]))
            out.append(f"  {r['mode']:>4d}  {r['damping_pct']:8.2f}  {r['freq_hz']:6.3f}  "
                       f"{r['eigenvalue'][0]:+8.4f} {r['eigenvalue'][1]:+8.4f}j   {g}")
        out.append(f"Table II form: top-{k_top} normalized participation factors")
        for r in self.table_rows(k_top):
            out.append(f"  M{r['mode']}: " + ", ".join(f"{n} {v:.2f}" for n, v in r["top_npf_short"]))
        return "\n".join(out)

    def to_dict(self, fmin=0.1, fmax=2.0, k_top=5):
        return {
            "modes": [m.to_dict(k_top) for m in self.oscillatory_modes(fmin, fmax)],
            "inter_area": [m.to_dict(k_top) for m in self.inter_area_modes()],
            "zero_modes": self.zero_modes,
            "unstable": self.unstable_counts(),
            "band_hz": list(self.band), "n_states": len(self.state_names),
            "step_s": self.step, **self.meta,
        }

    def all_eigenvalues_dict(self):
        zero = {z["index"] for z in self.zero_modes}
        out = []
        for i, lam in enumerate(self.eigenvalues):
            d = {"eigenvalue": [float(lam.real), float(lam.imag)], "zero_mode": i in zero}
            if self.mu is not None:
                d["mu"] = [float(self.mu[i].real), float(self.mu[i].imag)]
            out.append(d)
        return out


def step_to_continuous(mu, T):
    """lambda = log(mu)/T with the branch cut handled: real negative mu -> Im = pi/T (aliased)."""
    mu = np.asarray(mu, dtype=complex)
    with np.errstate(divide="ignore"):
        lam = np.log(mu) / T
    aliased = (np.abs(mu.imag) <= 1e-12 * np.maximum(1.0, np.abs(mu))) & (mu.real < 0)
    lam = np.where(aliased, np.log(np.abs(mu)) / T + 1j * np.pi / T, lam)
    lam = np.where(np.abs(mu) == 0, -np.inf + 0j, lam)
    return lam, aliased


def damping_pct(lam):
    lam = np.asarray(lam, dtype=complex)
    a = np.abs(lam)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(a > 0, -lam.real / a, 1.0)
    return 100.0 * z


def _kmeans(S, r, w, iterations=100):
    """Deterministic k-means of the rows of S into r groups: the first centre is the row of largest ``w``,
    each further one the row farthest from the centres so far, then Lloyd iterations.  Labels (n,)."""
    centres = [S[int(np.argmax(w))]]
    for _ in range(r - 1):
        d = np.min([np.sum((S - c) ** 2, axis=1) for c in centres], axis=0)
        centres.append(S[int(np.argmax(d))])
    C = np.array(centres)
    label = np.full(len(S), -1)
    for _ in range(iterations):
        new = np.argmin(((S[:, None, :] - C[None, :, :]) ** 2).sum(axis=2), axis=1)
        if np.array_equal(new, label):
            break
        label = new
        C = np.array([S[label == j].mean(axis=0) if np.any(label == j) else C[j] for j in range(r)])
    return label


def _silhouette(S, label) -> float:
    """Mean silhouette of a grouping (1: tight, well-separated groups; a machine alone in its group: 0)."""
    D = np.sqrt(((S[:, None, :] - S[None, :, :]) ** 2).sum(axis=2))
    out = []
    for i in range(len(S)):
        own = label == label[i]
        if own.sum() <= 1:
            out.append(0.0)
            continue
        a = D[i, own].sum() / (own.sum() - 1)
        b = min(D[i, label == j].mean() for j in set(label.tolist()) if j != label[i])
        out.append((b - a) / max(a, b) if max(a, b) > 0 else 0.0)
    return float(np.mean(out))


def coherent_areas(shapes: np.ndarray, gens, inertia=None) -> dict:
    """Areas of coherent machines from their speed-shape rows (``shapes``: n_gen x k, the in-phase
    components of k slow modes): the grouping into 2 .. min(k + 1, ceil(sqrt(n / 2))) areas (deterministic
    k-means; the usual rule of thumb bounds the count of groups of n points) with the best mean silhouette
    (the fewer areas on a tie).  {"C1": (gens), ...} in the order of the lowest machine."""
    S = np.asarray(shapes, float)
    n, k = S.shape
    gens = list(gens)
    if k == 0 or n < 3:
        return {"C1": tuple(gens)}
    w = np.ones(n) if inertia is None else np.asarray(inertia, float)
    best, best_score = None, -np.inf
    for r in range(2, max(2, min(k + 1, n - 1, int(np.ceil(np.sqrt(n / 2.0))))) + 1):
        label = _kmeans(S, r, w)
        score = _silhouette(S, label)
        if score > best_score + 1e-12:
            best, best_score = label, score
    groups = sorted({tuple(g for g, lab in zip(gens, best) if lab == j) for j in set(best.tolist())},
                    key=lambda t: t[0])
    return {f"C{j + 1}": g for j, g in enumerate(groups)}


def analyze(M, state_names, step=None, band=(0.1, 1.0), areas=None, em_share=0.4, significant=0.1,
            area_significant=0.2, inertia=None, zero_tol=1e-4, meta=None) -> ModalResult:
    """Eigen-analysis of ``M`` (continuous ``A``, or step-map Jacobian with ``step=T``); see module doc.
    ``areas``: {name: machines}, None for the 68-bus ``AREAS``, or ``"coherency"`` (from the slow modes)."""
    M = np.asarray(M, dtype=float)
    names = tuple(state_names)
    n = M.shape[0]
    if M.shape != (n, n) or len(names) != n:
        raise ValueError(f"matrix {M.shape} and {len(names)} state names do not match")
    if not np.all(np.isfinite(M)):
        raise ValueError("matrix has non-finite entries")
    ev, Phi = np.linalg.eig(M)
    Psi = np.linalg.inv(Phi)
    if step is None:
        lam, aliased, mu = ev.astype(complex), np.zeros(n, bool), None
    else:
        mu = ev.astype(complex)
        lam, aliased = step_to_continuous(mu, step)
    P = Phi * Psi.T                              # p_ki = Phi_ki Psi_ik (column i = mode i)
    absP = np.abs(P)
    split = [split_name(s) for s in names]
    is_em = np.array([s in EM_STATES for s, _ in split])
    is_delta = np.array([s == "delta" for s, _ in split])
    omega_idx = {g: k for k, (s, g) in enumerate(split) if s == "omega"}
    delta_idx = [k for k in range(n) if is_delta[k]]

    # zero mode(s): eigenvalue near 0 whose right eigenvector is (mostly) a common angle shift
    zero_modes = []
    for i in np.argsort(np.abs(lam)):
        if not np.isfinite(lam[i]) or abs(lam[i]) > max(zero_tol, 1e-2):
            break
        v = Phi[:, i]
        vn = np.abs(v) / (np.linalg.norm(v) or 1.0)
        d = v[delta_idx]
        common = float(np.abs(d.mean()) / (np.abs(d).max() or 1.0)) if delta_idx else 0.0
        angle_share = float(np.sum(vn[delta_idx] ** 2)) if delta_idx else 0.0
        if abs(lam[i]) <= zero_tol or (angle_share > 0.9 and common > 0.9):
            zero_modes.append({"index": int(i), "eigenvalue": [float(lam[i].real), float(lam[i].imag)],
                               "abs": float(abs(lam[i])), "angle_share": angle_share,
                               "common_shift": common,
                               "explanation": ("rotational invariance: a common shift of all rotor angles"
                                               if angle_share > 0.9 and common > 0.9 else
                                               "near-zero eigenvalue (not a pure angle shift)")})
    zero_set = {z["index"] for z in zero_modes}
    for z in zero_modes:
        v = np.abs(Phi[:, z["index"]])
        z["states"] = [names[k] for k in np.argsort(-v)[:3]]
        if z["angle_share"] > 0.9 and z["common_shift"] > 0.9:
            continue
        z["explanation"] = "near-zero eigenvalue: a neutral direction of " + ", ".join(z["states"]) + \
            " (e.g. adaptive parameter estimates with a quadratic update law, or a pure integrator)"
    n_angle = sum(1 for z in zero_modes if z["angle_share"] > 0.9 and z["common_shift"] > 0.9)
    if n_angle >= 2:
        for z in zero_modes:
            if z["angle_share"] > 0.9:
                z["explanation"] = ("double zero eigenvalue (Jordan block): common angle shift + uniform speed "
                                    "offset with no frequency-restoring torque (no governors, D = 0, "
                                    "frequency-independent loads); split numerically to about +-sqrt(rounding)")
    modes = []
    gens = sorted(omega_idx)
    wgt = np.ones(len(gens)) if inertia is None else np.asarray(inertia, float)[[g - 1 for g in gens]]
    meta = dict(meta or {})

    def em_of(p):
        """Share of the delta/omega states in a mode's participation ``p``, and whether its largest NPF is one."""
        return float(p[is_em].sum() / (p.sum() or 1.0)), bool(is_em[int(np.argmax(p))])

    def speed_shape(i):
        """Mode i's speed shape over ``gens``, normalized to its largest machine entry."""
        w = np.array([Phi[omega_idx[g], i] for g in gens])
        ref = w[int(np.argmax(np.abs(w)))]
        return w / ref if abs(ref) > 0 else w

    if isinstance(areas, str):
        if areas != "coherency":
            raise ValueError(f"areas: a dict, None or 'coherency', got {areas!r}")
        slow = []                                  # the electromechanical modes inside the band
        for i in range(n):
            if i in zero_set or not np.isfinite(lam[i]) or lam[i].imag <= 1e-9 or aliased[i] or not gens:
                continue
            f = float(lam[i].imag / (2 * np.pi))
            share, top_em = em_of(absP[:, i])
            if band[0] <= f <= band[1] and share >= em_share and top_em:
                slow.append(speed_shape(i).real)
        areas = coherent_areas(np.array(slow).T if slow else np.zeros((len(gens), 0)), gens, wgt)
        meta["areas"] = {a: list(g) for a, g in areas.items()}
        meta["areas_from"] = (f"coherency of the {len(slow)} electromechanical modes in {band[0]:g}-{band[1]:g} Hz "
                              "(the case has fewer than two areas)")
    for i in range(n):
        if i in zero_set or not np.isfinite(lam[i]) or lam[i].imag <= 1e-9:
            continue
        p = absP[:, i]
        pmax = p.max() or 1.0
        npf = p / pmax
        share, top_em = em_of(p)
        electromech = share >= em_share and top_em
        f = float(lam[i].imag / (2 * np.pi))
        shape = {}
        groups, gareas, inter, area_shape = [[], []], [[], []], False, {}
        if gens:
            ws = speed_shape(i)
            shape = {g: complex(ws[j]) for j, g in enumerate(gens)}
            proj = ws.real
            sig = np.abs(ws) >= significant
            # area-level shape: inertia-weighted mean (area COI) of the in-phase component
            acoi = {}
            for g, j in zip(gens, range(len(gens))):
                a = area_of(g, areas)
                s_, wsum = acoi.get(a, (0.0, 0.0))
                acoi[a] = (s_ + wgt[j] * proj[j], wsum + wgt[j])
            acoi = {a: s_ / wsum for a, (s_, wsum) in acoi.items()}
            pos = sorted([a for a, v in acoi.items() if v >= area_significant], key=_area_key)
            neg = sorted([a for a, v in acoi.items() if v <= -area_significant], key=_area_key)
            g1 = [g for j, g in enumerate(gens) if sig[j] and proj[j] > 0 and area_of(g, areas) in pos]
            g2 = [g for j, g in enumerate(gens) if sig[j] and proj[j] < 0 and area_of(g, areas) in neg]
            groups = [g1, g2]
            gareas = [pos, neg]
            area_shape = {a: float(v) for a, v in sorted(acoi.items(), key=lambda kv: _area_key(kv[0]))}
            cross = bool(pos and neg)
            inter = bool(electromech and band[0] <= f <= band[1] and cross and not aliased[i])
        modes.append(Mode(index=int(i), eigenvalue=complex(lam[i]), freq_hz=f,
                          damping_pct=float(damping_pct(lam[i])), npf=npf, participation=P[:, i],
                          right=Phi[:, i], left=Psi[i, :], em_share=share, electromechanical=electromech,
                          speed_shape=shape, groups=groups, group_areas=gareas, inter_area=inter,
                          area_shape=area_shape,
                          mu=None if mu is None else complex(mu[i]), aliased=bool(aliased[i]),
                          state_names=names))
    modes.sort(key=lambda m: m.freq_hz)
    return ModalResult(eigenvalues=lam, mu=mu, right=Phi, left=Psi, state_names=names, modes=modes,
                       zero_modes=zero_modes, band=tuple(band), step=step, meta=meta)


def _area_key(a):
    order = list(AREAS)
    return order.index(a) if a in order else len(order)


def match_modes(reference, candidates, key=lambda m: m.eigenvalue):
    """Pair each reference mode with the nearest candidate eigenvalue (greedy, unique)."""
    used, out = set(), []
    for r in reference:
        best, bd = None, np.inf
        for j, c in enumerate(candidates):
            if j in used:
                continue
            d = abs(key(r) - key(c))
            if d < bd:
                best, bd = j, d
        if best is not None:
            used.add(best)
        out.append((r, None if best is None else candidates[best], bd))
    return out
