"""Finish a bag whose writer did not close it (a killed launcher), and read such a bag meanwhile.

    lyapgrid bag repair bags/run1          (also done by ``lyapgrid analyse`` when it finds one)
    lyapgrid bag info bags/run1

A bag that :mod:`lyapgrid.bag_writer` was writing when its process died holds everything up to its
last checkpoint and opens with the plain rosbags reader, but its ``metadata.yaml`` is provisional
(``lyapgrid.status: recording``) and an MCAP file has no summary (or, killed inside a checkpoint,
ends in a partial record and has no footer at all).  A bag recorded before the checkpoints existed
may have no ``metadata.yaml`` at all.

:func:`scan` reads such a bag without trusting its end: sqlite3 through the file as it is (the last
commit), MCAP record by record, chunk by chunk, until the first record that is cut off or does not
parse.  :func:`repair` writes every recovered message into a new bag of the same storage with the
normal rosbags close (summary, footer, final ``metadata.yaml``), carries the custom data over, marks
the status, and swaps it in place of the old one (which is left untouched if anything fails).
"""
from __future__ import annotations

import json
import shutil
import sqlite3
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

from lyapgrid.bag_writer import MCAP_MAGIC, RECORDING, STATUS_KEY

REPAIRED_STATUS = "incomplete: the recorder stopped without closing the bag (finished by lyapgrid bag repair)"


class RepairError(ValueError):
    """The folder is not a bag this code can read or repair; one-line reason."""


def bag_dir(path) -> Path:
    p = Path(path)
    if p.is_file():
        p = p.parent
    if (p / "bag").is_dir():
        return p / "bag"
    return p / "parts" if (p / "parts").is_dir() else p      # parts never merged (lyapgrid.bag_parts)


def _storage_file(bag: Path):
    for ext, storage in ((".mcap", "mcap"), (".db3", "sqlite3")):
        files = sorted(bag.glob(f"*{ext}"))
        if files:
            return storage, files[0]
    return None, None


def read_metadata(bag: Path) -> dict | None:
    """The ``rosbag2_bagfile_information`` of ``metadata.yaml`` (None: no or unreadable file)."""
    p = bag / "metadata.yaml"
    if not p.exists():
        return None
    try:
        from ruamel.yaml import YAML
        return YAML(typ="safe").load(p.read_text())["rosbag2_bagfile_information"]
    except Exception:
        return None


def _mcap_has_summary(f: Path) -> bool | None:
    """True: a footer that points to a summary (closed normally); False: a footer without summary
    (a checkpoint's); None: no valid footer at all."""
    try:
        with open(f, "rb") as fh:
            fh.seek(0, 2)
            if fh.tell() < 8 + 37:
                return None
            fh.seek(-37, 2)
            tail = fh.read(37)
    except OSError:
        return None
    if tail[-8:] != MCAP_MAGIC or tail[:9] != b"\x02\x14\x00\x00\x00\x00\x00\x00\x00":
        return None
    return struct.unpack_from("<Q", tail, 9)[0] != 0


@dataclass
class BagState:
    bag: Path
    storage: str | None
    file: Path | None
    metadata_yaml: bool
    status: str | None              # custom_data lyapgrid.status
    closed: bool                    # the writer closed it (final metadata, MCAP summary)
    problem: str = ""               # why it needs a repair ('' = none)

    @property
    def needs_repair(self) -> bool:
        return bool(self.problem)

    def as_dict(self) -> dict:
        return {"bag": str(self.bag), "storage": self.storage, "file": str(self.file) if self.file else None,
                "metadata_yaml": self.metadata_yaml, "status": self.status, "closed": self.closed,
                "needs_repair": self.needs_repair, "problem": self.problem}


def inspect(path) -> BagState:
    bag = bag_dir(path)
    if not bag.is_dir():
        raise RepairError(f"{path}: no such bag folder")
    from lyapgrid.bag_parts import is_parts, part_dirs
    if is_parts(bag):                          # the processes' parts, never merged (a killed launcher)
        ps = part_dirs(bag)
        if not ps:
            raise RepairError(f"{bag}: no bag parts in it")
        st0 = inspect(ps[0])
        meta = read_metadata(ps[0]) or {}
        status = (meta.get("custom_data") or {}).get(STATUS_KEY, st0.status)
        return BagState(bag, st0.storage, None, False, status, False,
                        f"{len(ps)} bag parts never merged into one bag (the launcher did not finish)")
    storage, f = _storage_file(bag)
    if f is None:
        raise RepairError(f"{bag}: no .mcap or .db3 file: not a rosbag2 bag")
    meta = read_metadata(bag)
    status = ((meta or {}).get("custom_data") or {}).get(STATUS_KEY)
    problems = []
    if meta is None:
        problems.append("no readable metadata.yaml")
    elif status == RECORDING:
        problems.append("metadata.yaml is provisional (the writer never closed the bag)")
    if storage == "mcap":
        s = _mcap_has_summary(f)
        if s is None:
            problems.append("the MCAP file ends without a footer (cut off while writing)")
        elif not s and status != RECORDING and meta is not None:
            pass                                     # an MCAP without summary written by another tool
    return BagState(bag, storage, f, meta is not None, status, not problems, "; ".join(problems))


# ---------------------------------------------------------------------------- tolerant scan
@dataclass
class Scan:
    """What :func:`scan` recovered: connections (id -> (topic, msgtype, msgdef or '')) and messages
    in file order; ``dropped_bytes``: the tail that was cut off or did not parse."""
    storage: str
    connections: dict = field(default_factory=dict)
    messages: list = field(default_factory=list)       # (conn_id, timestamp, raw)
    dropped_bytes: int = 0
    note: str = ""


def scan(path) -> Scan:
    st = inspect(path)
    return _scan_mcap(st.file) if st.storage == "mcap" else _scan_sqlite(st.file)


def _scan_sqlite(db: Path) -> Scan:
    out = Scan("sqlite3")
    try:
        # immutable: read the file as it is (the last commit; the writer never spills uncommitted pages)
        con = sqlite3.connect(f"file:{db}?immutable=1", uri=True)
    except sqlite3.Error as e:
        raise RepairError(f"{db}: unreadable sqlite3 bag ({e})") from None
    try:
        defs = {}
        try:
            defs = {t: d for t, d in con.execute("SELECT topic_type, encoded_message_definition FROM message_definitions")}
        except sqlite3.DatabaseError:
            pass
        for i, n, t in con.execute("SELECT id, name, type FROM topics"):
            out.connections[i] = (n, t, defs.get(t, ""))
        for tid, ts, data in con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id"):
            if tid in out.connections:
                out.messages.append((tid, ts, bytes(data)))
    except sqlite3.DatabaseError as e:
        raise RepairError(f"{db}: unreadable sqlite3 bag ({e})") from None
    finally:
        con.close()
    return out


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        try:
            from compression import zstd          # Python 3.14
        except ImportError:
            from backports import zstd
        return zstd.decompress(data)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise RepairError(f"MCAP chunk compression {compression!r} is not supported")


def _str(b: bytes, pos: int):
    (n,) = struct.unpack_from("<I", b, pos)
    pos += 4
    if pos + n > len(b):
        raise ValueError("string runs past its record")
    return b[pos:pos + n].decode(), pos + n


def _records(buf: bytes, pos: int, end: int):
    """(opcode, body, start offset) of each complete record in buf[pos:end]; stops before a record
    that runs past ``end`` (yields ('cut', None, offset))."""
    while pos < end:
        if pos + 9 > end:
            yield "cut", None, pos
            return
        op = buf[pos]
        (n,) = struct.unpack_from("<Q", buf, pos + 1)
        if pos + 9 + n > end:
            yield "cut", None, pos
            return
        yield op, buf[pos + 9:pos + 9 + n], pos
        pos += 9 + n


def _scan_mcap(f: Path) -> Scan:
    out = Scan("mcap")
    buf = f.read_bytes()
    if not buf.startswith(MCAP_MAGIC):
        raise RepairError(f"{f}: not an MCAP file (bad magic)")
    schemas = {}

    def handle(op, body):
        if op == 0x03:                                            # Schema: id, name, encoding, data
            sid = struct.unpack_from("<H", body)[0]
            name, p = _str(body, 2)
            _enc, p = _str(body, p)
            (n,) = struct.unpack_from("<I", body, p)
            schemas[sid] = (name, body[p + 4:p + 4 + n].decode("utf-8", "replace"))
        elif op == 0x04:                                          # Channel: id, schema id, topic, encoding
            cid, sid = struct.unpack_from("<HH", body)
            topic, _ = _str(body, 4)
            name, msgdef = schemas.get(sid, ("", ""))
            out.connections[cid] = (topic, name, msgdef)
        elif op == 0x05:                                          # Message: channel, seq, log time, publish time
            cid, _seq, log_time = struct.unpack_from("<HIQ", body)
            if cid in out.connections:
                out.messages.append((cid, log_time, bytes(body[22:])))

    pos, end = len(MCAP_MAGIC), len(buf)
    if len(buf) >= 45 and buf[-8:] == MCAP_MAGIC:
        end = len(buf) - 8                                        # do not read the closing magic as a record
    for op, body, at in _records(buf, pos, end):
        if op == "cut":
            out.dropped_bytes = len(buf) - at
            out.note = f"cut off at byte {at} of {len(buf)}"
            break
        if op in (0x0F, 0x02):                                    # DataEnd / Footer: the data section ends here
            break
        if op == 0x06:                                            # Chunk
            try:
                _t0, _t1, size, _crc = struct.unpack_from("<QQQI", body)
                comp, p = _str(body, 28)
                (clen,) = struct.unpack_from("<Q", body, p)
                inner = _decompress(bytes(body[p + 8:p + 8 + clen]), comp, size)
                n0, c0 = len(out.messages), dict(out.connections)
                try:
                    for iop, ibody, _ in _records(inner, 0, len(inner)):
                        if iop == "cut":
                            raise ValueError("chunk content cut off")
                        handle(iop, ibody)
                except BaseException:
                    del out.messages[n0:]                         # a chunk is taken whole or not at all
                    out.connections = c0
                    raise
            except (ValueError, struct.error, RepairError) as e:
                out.dropped_bytes = len(buf) - at
                out.note = f"unreadable chunk at byte {at} ({e})"
                break
        else:
            try:
                handle(op, body)
            except (ValueError, struct.error) as e:
                out.dropped_bytes = len(buf) - at
                out.note = f"unreadable record at byte {at} ({e})"
                break
    return out


# ---------------------------------------------------------------------------- repair
def _run_metadata(sc: Scan) -> str | None:
    """The JSON of the run's /run/metadata message, if the bag holds one."""
    import msgs_schema as ms
    ids = [i for i, (t, _, _) in sc.connections.items() if t == ms.RUN_METADATA_TOPIC]
    if not ids:
        return None
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    for cid, _, raw in sc.messages:
        if cid in ids:
            try:
                return ts.deserialize_cdr(raw, ms.STRING_TYPE).data
            except Exception:
                return None
    return None


def repair(path, force: bool = False) -> dict:
    """Finish the bag at ``path`` (see module docstring); returns what was done.  A bag that needs
    no repair is left alone (``force`` rewrites it anyway)."""
    from lyapgrid.bag_writer import BagWriter
    st = inspect(path)
    report = {"bag": str(st.bag), "storage": st.storage, "was": st.problem or "complete", "repaired": False}
    if not st.needs_repair and not force:
        return report
    from lyapgrid.bag_parts import is_parts
    if is_parts(st.bag):
        return _repair_parts(st, report)
    sc = scan(st.bag)
    old_meta = read_metadata(st.bag) or {}
    custom = dict(old_meta.get("custom_data") or {})
    if "lyapgrid.metadata" not in custom:
        m = _run_metadata(sc)
        if m is not None:
            custom["lyapgrid.metadata"] = m
    if custom.get(STATUS_KEY) in (None, RECORDING):
        custom[STATUS_KEY] = REPAIRED_STATUS
    work = st.bag.with_name(f".{st.bag.name}.repairing")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    tmp = work / st.bag.name                      # same folder name: the storage file keeps its name
    w = BagWriter(tmp, storage=st.storage)
    skipped = []
    try:
        conns = {}
        for cid, (topic, msgtype, msgdef) in sorted(sc.connections.items()):
            try:
                if msgtype in w.ts.types:
                    conns[cid] = w.add_connection(topic, msgtype)
                else:
                    rihs = next((x["topic_metadata"].get("type_description_hash") for x in
                                 old_meta.get("topics_with_message_count", []) if x["topic_metadata"]["name"] == topic), "")
                    if not (msgdef and rihs):
                        raise ValueError("type unknown and no definition recorded")
                    conns[cid] = w.writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs)
            except Exception as e:
                skipped.append(f"{topic} ({msgtype}): {e}")
        n = 0
        for cid, stamp, raw in sc.messages:
            c = conns.get(cid)
            if c is not None:
                w.write(c, stamp, raw)
                n += 1
        info = {"at_unix": time.time(), "messages": n, "dropped_bytes": sc.dropped_bytes, "was": st.problem,
                "skipped_topics": skipped, "note": sc.note}
        w.close({**custom, "lyapgrid.repair": json.dumps(info)})
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    old = work / (st.bag.name + ".before-repair")
    st.bag.rename(old)
    tmp.rename(st.bag)
    shutil.rmtree(work, ignore_errors=True)
    report.update(repaired=True, messages=n, dropped_bytes=sc.dropped_bytes, skipped_topics=skipped,
                  status=custom[STATUS_KEY], note=sc.note)
    return report


def _repair_parts(st: BagState, report: dict) -> dict:
    """Repair the parts that need it, then merge them into the run's bag (``RUN/bag``)."""
    from lyapgrid.bag_parts import merge, part_dirs
    ps = part_dirs(st.bag)
    fixed = []
    for d in ps:
        if inspect(d).needs_repair:
            repair(d)
            fixed.append(d.name)
    custom = dict((read_metadata(ps[0]) or {}).get("custom_data") or {})
    if custom.get(STATUS_KEY) in (None, RECORDING, REPAIRED_STATUS, "part closed"):
        custom[STATUS_KEY] = REPAIRED_STATUS
    custom["lyapgrid.repair"] = json.dumps({"at_unix": time.time(), "was": st.problem, "parts_repaired": fixed})
    n = merge(st.bag.parent, custom, st.storage or "mcap")
    report.update(bag=str(st.bag.parent / "bag"), repaired=True, messages=n, dropped_bytes=0, skipped_topics=[],
                  status=custom[STATUS_KEY], note=f"merged {len(ps)} parts ({len(fixed)} repaired first)")
    return report


def iter_raw_tolerant(path):
    """(topic, msgtype, timestamp, raw) of a bag that the plain reader cannot open, in file order."""
    sc = scan(path)
    for cid, stamp, raw in sc.messages:
        topic, msgtype, _ = sc.connections[cid]
        yield topic, msgtype, stamp, raw
