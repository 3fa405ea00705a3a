"""PSS/E files as records: the power-flow ``.raw`` (revisions 32 and 33) and the dynamics ``.dyr``.

This module knows the *format* only: it turns the text into lists of plain dicts with named fields
(PSS/E's own field names, lower case), each carrying the line it starts on, and writes such records
back as text.  What the records mean for this project (bus types, per unit, transformer ratios,
which dynamic model becomes which of ours) is :mod:`grid_sim_node.data.psse_case`.

Written for this project (no parser of the package index reads both files without pulling a whole
simulator in; ANDES, which does, may not be a run-time dependency).  Supported, from the PSS/E
Program Operation Manual's data formats:

* raw: case identification, bus, load, fixed shunt, generator, non-transformer branch, two- and
  three-winding transformer, area, zone and switched-shunt data; the owner, inter-area transfer and
  multi-section line groupings are read past (they change no impedance and no injection).  DC lines,
  VSC lines, impedance correction tables, FACTS devices, GNE devices and induction machines with
  any record are refused (a one-line error): the project has no model for them.
* dyr: every record ``IBUS 'MODEL' ID values... /``; the models of ``DYR_MODELS`` with their field
  counts are checked; any other model name is refused with its file and line.

Every error is a :class:`CaseError` whose message is one line: ``FILE:LINE: what (record ...)``.
"""
from __future__ import annotations

import math
from pathlib import Path


class CaseError(ValueError):
    """A case file is wrong or uses something the project cannot represent; one line naming file and line."""


# ----------------------------------------------------------------------------------------- tokens
def split_fields(text: str):
    """Fields of one PSS/E data line (before any ``/`` comment): comma- or blank-separated, quoted
    strings kept whole (quotes removed).  An empty field between two commas is ``None`` (the default).
    Returns (fields, comment) with comment the text after an unquoted ``/`` (or None)."""
    fields, i, n = [], 0, len(text)
    had_comma = False
    comment = None
    while i < n:
        c = text[i]
        if c in "'\"":
            j = text.find(c, i + 1)
            if j < 0:
                raise ValueError("unterminated quoted string")
            fields.append(text[i + 1:j])
            # a quoted field must be followed by a separator, a comment or the end
            i, had_comma = _past_separator(text, j + 1)
            continue
        if c == "/":
            comment = text[i + 1:]
            break
        if c == ",":
            if had_comma or not fields:
                fields.append(None)    # ",," or a leading comma: a defaulted field
            had_comma = True
            i += 1
            continue
        if c in " \t\r\n":
            i += 1
            continue
        j = i
        while j < n and text[j] not in ", \t\r\n/'\"":
            j += 1
        fields.append(text[i:j])
        i, had_comma = _past_separator(text, j)
    return fields, comment


def _past_separator(text: str, i: int) -> tuple:
    """After a field: skip blanks and one comma; (the index after them, whether there was a comma)."""
    n = len(text)
    while i < n and text[i] in " \t":
        i += 1
    if i < n and text[i] == ",":
        return i + 1, True
    return i, False


def _num(tok, default, where, name, kind=float):
    if tok is None or tok == "":
        if default is _REQUIRED:
            raise CaseError(f"{where}: field {name} is missing")
        return default
    try:
        v = kind(float(tok)) if kind is int else float(tok)
    except ValueError:
        raise CaseError(f"{where}: field {name} is not a number: {tok!r}") from None
    if not math.isfinite(v):
        raise CaseError(f"{where}: field {name} is not finite: {tok!r}")
    return v


_REQUIRED = object()
S = "str"   # a string field


def _record(fields, spec, where, what):
    """Named record from positional fields: spec = ((name, kind, default), ...); kind int/float/S."""
    if len(fields) > len(spec) + 8:          # some writers append fields of later revisions; far more is wrong
        raise CaseError(f"{where}: {what} record has {len(fields)} fields, at most {len(spec)} expected")
    rec = {}
    for k, (name, kind, default) in enumerate(spec):
        tok = fields[k] if k < len(fields) else None
        if kind is S:
            if tok is None:
                if default is _REQUIRED:
                    raise CaseError(f"{where}: {what} record: field {name} is missing")
                tok = default
            rec[name] = tok.strip() if isinstance(tok, str) else tok
        else:
            if tok is None and default is _REQUIRED:
                raise CaseError(f"{where}: {what} record ends before field {name} "
                                f"({len(fields)} fields, {sum(1 for s in spec if s[2] is _REQUIRED)} required)")
            rec[name] = _num(tok, default, where, name, kind)
    return rec


# ------------------------------------------------------------------------------- raw field specs
R = _REQUIRED
BUS = (("i", int, R), ("name", S, ""), ("baskv", float, 0.0), ("ide", int, 1), ("area", int, 1),
       ("zone", int, 1), ("owner", int, 1), ("vm", float, 1.0), ("va", float, 0.0),
       ("nvhi", float, 1.1), ("nvlo", float, 0.9), ("evhi", float, 1.1), ("evlo", float, 0.9))
LOAD = (("i", int, R), ("id", S, "1"), ("status", int, 1), ("area", int, 1), ("zone", int, 1),
        ("pl", float, 0.0), ("ql", float, 0.0), ("ip", float, 0.0), ("iq", float, 0.0),
        ("yp", float, 0.0), ("yq", float, 0.0), ("owner", int, 1), ("scale", int, 1), ("intrpt", int, 0))
FIXED_SHUNT = (("i", int, R), ("id", S, "1"), ("status", int, 1), ("gl", float, 0.0), ("bl", float, 0.0))
GENERATOR = (("i", int, R), ("id", S, "1"), ("pg", float, 0.0), ("qg", float, 0.0), ("qt", float, 9999.0),
             ("qb", float, -9999.0), ("vs", float, 1.0), ("ireg", int, 0), ("mbase", float, None),
             ("zr", float, 0.0), ("zx", float, 1.0), ("rt", float, 0.0), ("xt", float, 0.0), ("gtap", float, 1.0),
             ("stat", int, 1), ("rmpct", float, 100.0), ("pt", float, 9999.0), ("pb", float, -9999.0),
             ("o1", int, 1), ("f1", float, 1.0), ("o2", int, 0), ("f2", float, 1.0), ("o3", int, 0),
             ("f3", float, 1.0), ("o4", int, 0), ("f4", float, 1.0), ("wmod", int, 0), ("wpf", float, 1.0))
BRANCH = (("i", int, R), ("j", int, R), ("ckt", S, "1"), ("r", float, 0.0), ("x", float, R), ("b", float, 0.0),
          ("ratea", float, 0.0), ("rateb", float, 0.0), ("ratec", float, 0.0), ("gi", float, 0.0),
          ("bi", float, 0.0), ("gj", float, 0.0), ("bj", float, 0.0), ("st", int, 1), ("met", int, 1),
          ("len", float, 0.0), ("o1", int, 1), ("f1", float, 1.0), ("o2", int, 0), ("f2", float, 1.0),
          ("o3", int, 0), ("f3", float, 1.0), ("o4", int, 0), ("f4", float, 1.0))
XF1 = (("i", int, R), ("j", int, R), ("k", int, 0), ("ckt", S, "1"), ("cw", int, 1), ("cz", int, 1),
       ("cm", int, 1), ("mag1", float, 0.0), ("mag2", float, 0.0), ("nmetr", int, 2), ("name", S, ""),
       ("stat", int, 1), ("o1", int, 1), ("f1", float, 1.0), ("o2", int, 0), ("f2", float, 1.0),
       ("o3", int, 0), ("f3", float, 1.0), ("o4", int, 0), ("f4", float, 1.0), ("vecgrp", S, ""))
XF_Z2 = (("r1_2", float, 0.0), ("x1_2", float, R), ("sbase1_2", float, None))
XF_Z3 = XF_Z2 + (("r2_3", float, 0.0), ("x2_3", float, R), ("sbase2_3", float, None),
                 ("r3_1", float, 0.0), ("x3_1", float, R), ("sbase3_1", float, None),
                 ("vmstar", float, 1.0), ("anstar", float, 0.0))


def _winding(n):
    return ((f"windv{n}", float, None), (f"nomv{n}", float, 0.0), (f"ang{n}", float, 0.0),
            (f"rata{n}", float, 0.0), (f"ratb{n}", float, 0.0), (f"ratc{n}", float, 0.0),
            (f"cod{n}", int, 0), (f"cont{n}", int, 0), (f"rma{n}", float, 1.1), (f"rmi{n}", float, 0.9),
            (f"vma{n}", float, 1.1), (f"vmi{n}", float, 0.9), (f"ntp{n}", int, 33), (f"tab{n}", int, 0),
            (f"cr{n}", float, 0.0), (f"cx{n}", float, 0.0), (f"cnxa{n}", float, 0.0))


XF_W1, XF_W2, XF_W3 = _winding(1), _winding(2), _winding(3)
XF_W2_SHORT = (("windv2", float, None), ("nomv2", float, 0.0))
AREA = (("i", int, R), ("isw", int, 0), ("pdes", float, 0.0), ("ptol", float, 10.0), ("arname", S, ""))
ZONE = (("i", int, R), ("zoname", S, ""))
SWITCHED_SHUNT = (("i", int, R), ("modsw", int, 1), ("adjm", int, 0), ("stat", int, 1), ("vswhi", float, 1.0),
                  ("vswlo", float, 1.0), ("swrem", int, 0), ("rmpct", float, 100.0), ("rmidnt", S, ""),
                  ("binit", float, 0.0)) + tuple(x for k in range(1, 9)
                                                  for x in ((f"n{k}", int, 0), (f"b{k}", float, 0.0)))

# The sections of a revision 32/33 file, in order: (key, title, what is done with a record).
RAW_SECTIONS = (
    ("buses", "bus", "read"), ("loads", "load", "read"), ("fixed_shunts", "fixed shunt", "read"),
    ("generators", "generator", "read"), ("branches", "branch", "read"), ("transformers", "transformer", "read"),
    ("areas", "area interchange", "read"), ("dc_lines", "two-terminal dc line", "refuse"),
    ("vsc_lines", "VSC dc line", "refuse"), ("impedance_tables", "impedance correction table", "refuse"),
    ("mtdc_lines", "multi-terminal dc line", "refuse"), ("multi_section", "multi-section line", "skip"),
    ("zones", "zone", "read"), ("transfers", "inter-area transfer", "skip"), ("owners", "owner", "skip"),
    ("facts", "FACTS device", "refuse"), ("switched_shunts", "switched shunt", "read"),
    ("gne", "GNE device", "refuse"), ("induction_machines", "induction machine", "refuse"),
)
SUPPORTED_REVISIONS = (32, 33)


class _Lines:
    """Numbered data lines of a file (the 'Q' line ends everything)."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.lines = text.splitlines()
        self.k = 0

    def where(self, lineno=None):
        return f"{self.path}:{lineno if lineno is not None else self.k}"

    def next(self, what):
        """(lineno, fields) of the next line; CaseError at the end of the file."""
        while self.k < len(self.lines):
            self.k += 1
            line = self.lines[self.k - 1]
            if not line.strip():
                continue
            try:
                fields, _ = split_fields(line)
            except ValueError as e:
                raise CaseError(f"{self.where()}: {e} ({what})") from None
            return self.k, fields
        raise CaseError(f"{self.path}:{len(self.lines)}: the file ends inside the {what} (truncated file?)")

    def peek_is_end(self):
        """True at the end of the file or at a 'Q' line."""
        j = self.k
        while j < len(self.lines) and not self.lines[j].strip():
            j += 1
        return j >= len(self.lines) or self.lines[j].strip().upper().startswith("Q")


def _is_terminator(fields):
    return bool(fields) and fields[0] is not None and fields[0].strip() in ("0", "Q", "q")


def read_raw(path) -> dict:
    """The records of a PSS/E revision 32 or 33 raw file: ``{"header": ..., "buses": [...], ...}``.

    Each record is a dict of PSS/E field names (lower case) plus ``line`` (where it starts)."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise CaseError(f"{path}: cannot read the raw file: {e.strerror or e}") from None
    src = _Lines(path, text)
    ln, f = src.next("case identification data")
    head = _record(f, (("ic", int, 0), ("sbase", float, 100.0), ("rev", int, None), ("xfrrat", int, 0),
                       ("nxfrat", int, 0), ("basfrq", float, 60.0)), src.where(ln), "case identification")
    if head["rev"] is None:
        raise CaseError(f"{src.where(ln)}: the case identification gives no revision (REV); "
                        f"only PSS/E revisions {SUPPORTED_REVISIONS} are read")
    if head["rev"] not in SUPPORTED_REVISIONS:
        raise CaseError(f"{src.where(ln)}: PSS/E raw revision {head['rev']} is not supported "
                        f"(revisions {', '.join(map(str, SUPPORTED_REVISIONS))} are read)")
    if head["sbase"] <= 0:
        raise CaseError(f"{src.where(ln)}: system base SBASE must be > 0, got {head['sbase']}")
    titles = [src.lines[ln].strip() if ln < len(src.lines) else "",
              src.lines[ln + 1].strip() if ln + 1 < len(src.lines) else ""]
    src.k = ln + 2
    head["titles"] = titles
    out = {"header": head, "file": str(path)}
    for key, title, action in RAW_SECTIONS:
        recs = []
        out[key] = recs
        if key in ("gne", "induction_machines") and src.peek_is_end():
            break                  # revision 32 has no induction machine section; older writers stop before GNE
        while True:
            ln, f = src.next(f"{title} data")
            if _is_terminator(f):
                if f[0].strip().upper() == "Q":
                    if key not in ("gne", "induction_machines"):
                        raise CaseError(f"{src.where(ln)}: 'Q' (end of data) before the end of the {title} "
                                        "data: sections are missing (truncated file?)")
                    return out
                break
            where = src.where(ln)
            if action == "refuse":
                raise CaseError(f"{where}: {title} data are not supported by lyapgrid (record {_show(f)})")
            if action == "skip":
                continue
            if key == "transformers":
                recs.append(_read_transformer(src, ln, f))
                continue
            spec = {"buses": BUS, "loads": LOAD, "fixed_shunts": FIXED_SHUNT, "generators": GENERATOR,
                    "branches": BRANCH, "areas": AREA, "zones": ZONE, "switched_shunts": SWITCHED_SHUNT}[key]
            rec = _record(f, spec, where, title)
            rec["line"] = ln
            recs.append(rec)
    return out


def _show(fields, n=4):
    return ", ".join("" if x is None else str(x) for x in fields[:n]) + (", ..." if len(fields) > n else "")


def _read_transformer(src: _Lines, ln, f):
    where = src.where(ln)
    rec = _record(f, XF1, where, "transformer")
    three = rec["k"] != 0
    ln2, f2 = src.next(f"transformer record of line {ln}")
    if _is_terminator(f2) and len(f2) == 1:
        raise CaseError(f"{src.where(ln2)}: the transformer record that starts on line {ln} ends after one line "
                        "(4 lines for a two-winding, 5 for a three-winding transformer)")
    rec.update(_record(f2, XF_Z3 if three else XF_Z2, src.where(ln2), "transformer impedance"))
    ln3, f3 = src.next(f"transformer record of line {ln}")
    rec.update(_record(f3, XF_W1, src.where(ln3), "transformer winding 1"))
    ln4, f4 = src.next(f"transformer record of line {ln}")
    rec.update(_record(f4, XF_W2 if three else XF_W2_SHORT, src.where(ln4), "transformer winding 2"))
    if three:
        ln5, f5 = src.next(f"transformer record of line {ln}")
        rec.update(_record(f5, XF_W3, src.where(ln5), "transformer winding 3"))
    rec["line"] = ln
    return rec


# ----------------------------------------------------------------------------------------- dyr
# model -> (kind, integer parameters ICON, real parameters CON); names in PSS/E's order.
DYR_MODELS = {
    "GENROU": ("machine", (), ("Tdo1", "Tdo2", "Tqo1", "Tqo2", "H", "D", "Xd", "Xq", "Xd1", "Xq1", "Xd2", "Xl",
                               "S1", "S12")),
    "GENSAL": ("machine", (), ("Tdo1", "Tdo2", "Tqo2", "H", "D", "Xd", "Xq", "Xd1", "Xd2", "Xl", "S1", "S12")),
    "GENCLS": ("machine", (), ("H", "D")),
    "EXST1": ("exciter", (), ("TR", "VIMAX", "VIMIN", "TC", "TB", "KA", "TA", "VRMAX", "VRMIN", "KC", "KF", "TF")),
    "ESST1A": ("exciter", ("UEL", "VOS"), ("TR", "VIMAX", "VIMIN", "TC", "TB", "TC1", "TB1", "KA", "TA", "VAMAX",
                                          "VAMIN", "VRMAX", "VRMIN", "KC", "KF", "TF", "KLR", "ILR")),
    "SEXS": ("exciter", (), ("TA_TB", "TB", "K", "TE", "EMIN", "EMAX")),
    "IEEEX1": ("exciter", (), ("TR", "KA", "TA", "TB", "TC", "VRMAX", "VRMIN", "KE", "TE", "KF", "TF1", "SWITCH",
                               "E1", "SE1", "E2", "SE2")),
    "EXDC2": ("exciter", (), ("TR", "KA", "TA", "TB", "TC", "VRMAX", "VRMIN", "KE", "TE", "KF", "TF1", "SWITCH",
                              "E1", "SE1", "E2", "SE2")),
    "ESDC2A": ("exciter", (), ("TR", "KA", "TA", "TB", "TC", "VRMAX", "VRMIN", "KE", "TE", "KF", "TF1", "SWITCH",
                               "E1", "SE1", "E2", "SE2")),
    "IEEET1": ("exciter", (), ("TR", "KA", "TA", "VRMAX", "VRMIN", "KE", "TE", "KF", "TF", "SWITCH", "E1", "SE1",
                               "E2", "SE2")),
    "ESST3A": ("exciter", (), ("TR", "VIMAX", "VIMIN", "KM", "TC", "TB", "KA", "TA", "VRMAX", "VRMIN", "KG", "KP",
                               "KI", "VBMAX", "KC", "XL", "VGMAX", "THETAP", "TM", "VMMAX", "VMMIN")),
    "IEEEST": ("pss", ("J", "K"), ("A1", "A2", "A3", "A4", "A5", "A6", "T1", "T2", "T3", "T4", "T5", "T6", "KS",
                                   "LSMAX", "LSMIN", "VCU", "VCL")),
    "ST2CUT": ("pss", ("M1", "K1BUS", "M2", "K2BUS"), ("K1", "K2", "T1", "T2", "T3", "T4", "T5", "T6", "T7", "T8",
                                                        "T9", "T10", "LSMAX", "LSMIN", "VCU", "VCL")),
    "TGOV1": ("governor", (), ("R", "T1", "VMAX", "VMIN", "T2", "T3", "Dt")),
    "IEEEG1": ("governor", ("JBUS", "M"), ("K", "T1", "T2", "T3", "UO", "UC", "PMAX", "PMIN", "T4", "K1", "K2",
                                          "T5", "K3", "K4", "T6", "K5", "K6", "T7", "K7", "K8")),
}


def read_dyr(path) -> list:
    """The records of a dyr file: ``[{"bus", "model", "id", "kind", "icon": {...}, "con": {...}, "line"}]``.

    Records whose first field is not a bus number are event or extension records of other tools
    (ANDES writes ``Line 'Toggle' ...``); they are returned with ``kind == "foreign"`` so that the
    caller can name them, never silently dropped."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise CaseError(f"{path}: cannot read the dyr file: {e.strerror or e}") from None
    recs, cur, start = [], [], None
    lines = text.splitlines()
    for ln, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("//"):
            continue
        try:
            fields, comment = split_fields(line)
        except ValueError as e:
            raise CaseError(f"{path}:{ln}: {e}") from None
        if start is None and fields:
            start = ln
        cur += [x for x in fields if x is not None]
        if comment is not None:              # '/' ends the record
            if cur:
                recs.append(_dyr_record(path, start, cur))
            cur, start = [], None
    if cur:
        raise CaseError(f"{path}:{start}: the record that starts here has no closing '/' "
                        f"(truncated file? record {_show(cur)})")
    return recs


def _dyr_record(path, ln, toks):
    where = f"{path}:{ln}"
    if len(toks) < 3:
        raise CaseError(f"{where}: a dyr record needs at least IBUS 'MODEL' ID (record {_show(toks)})")
    try:
        bus = int(float(toks[0]))
    except ValueError:
        return {"bus": None, "model": str(toks[1]).strip(), "id": None, "kind": "foreign", "tokens": toks, "line": ln}
    model = str(toks[1]).strip().upper()
    gid = str(toks[2]).strip()
    if model not in DYR_MODELS:
        raise CaseError(f"{where}: unknown dyr model {model!r} at bus {bus} id {gid!r} "
                        f"(known: {', '.join(sorted(DYR_MODELS))})")
    kind, icons, cons = DYR_MODELS[model]
    vals = toks[3:]
    if len(vals) != len(icons) + len(cons):
        raise CaseError(f"{where}: {model} record of bus {bus} id {gid!r} has {len(vals)} values, "
                        f"{len(icons) + len(cons)} expected ({len(icons)} ICON, {len(cons)} CON)")
    rec = {"bus": bus, "model": model, "id": gid, "kind": kind, "line": ln, "icon": {}, "con": {}}
    for name, tok in zip(icons, vals[:len(icons)]):
        rec["icon"][name] = _num(tok, _REQUIRED, where, f"{model} {name}", int)
    for name, tok in zip(cons, vals[len(icons):]):
        rec["con"][name] = _num(tok, _REQUIRED, where, f"{model} {name}")
    return rec


# ----------------------------------------------------------------------------------------- writing
def fmt(v) -> str:
    """A number as PSS/E reads it back exactly enough (12 significant digits), strings quoted."""
    if isinstance(v, str):
        return "'" + v + "'"
    if isinstance(v, (bool, int)) and not isinstance(v, float):
        return str(int(v))
    return f"{float(v):.12g}"


def write_record(values) -> str:
    return ", ".join(fmt(v) for v in values)


def write_dyr_record(bus: int, model: str, gid: str, icons=(), cons=()) -> str:
    """One dyr record, five values a line, ending with '/'."""
    vals = [str(int(x)) for x in icons] + [f"{float(x):.12g}" for x in cons]
    head = f"{bus} '{model}' '{gid}'"
    rows = [head + " " + " ".join(vals[:4])]
    for k in range(4, len(vals), 5):
        rows.append("    " + " ".join(vals[k:k + 5]))
    return "\n".join(rows) + " /"
