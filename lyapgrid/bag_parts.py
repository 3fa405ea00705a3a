"""The run's bag from its parts: each process recorded what it published into its own bag part
(``RUN/parts/NAME``, :mod:`ros_runtime.recording`; the launcher's own messages in
``RUN/parts/launcher``); at the end of the run the launcher merges them, in timestamp order, into
the run's one rosbag2 bag ``RUN/bag`` and removes the parts.

A run whose launcher was killed keeps its parts: each opens with the plain rosbags reader (every
part checkpoints every second), :func:`iter_parts` reads them as one (what ``read_bag`` and
``lyapgrid analyse`` do), and ``lyapgrid bag repair RUN`` repairs the parts that need it and merges
them (:func:`merge`).
"""
from __future__ import annotations

import heapq
import shutil
from pathlib import Path

PARTS = "parts"
LAUNCHER_PART = "launcher"


def parts_dir(run_dir) -> Path:
    return Path(run_dir) / PARTS


def part_dirs(parts: Path) -> list:
    """The part bags in ``parts`` (folders with a storage file), the launcher's first."""
    if not parts.is_dir():
        return []
    ds = [d for d in sorted(parts.iterdir())
          if d.is_dir() and (any(d.glob("*.mcap")) or any(d.glob("*.db3")))]
    return sorted(ds, key=lambda d: d.name != LAUNCHER_PART)


def is_parts(path) -> bool:
    p = Path(path)
    return p.name == PARTS and p.is_dir()


def iter_parts(parts: Path):
    """(topic, msgtype, timestamp, raw) of every part, merged in timestamp order (each part is in
    non-decreasing timestamp order: its writer keeps it so)."""
    from lyapgrid.bag_reader import iter_raw
    its = [((ts, i, topic, msgtype, raw) for topic, msgtype, ts, raw in iter_raw(d))
           for i, d in enumerate(part_dirs(parts))]
    for ts, _, topic, msgtype, raw in heapq.merge(*its, key=lambda x: (x[0], x[1])):
        yield topic, msgtype, ts, raw


def merge(run_dir, custom: dict, storage: str = "mcap", remove: bool = True) -> int:
    """Write ``RUN/bag`` from ``RUN/parts`` (closed with ``custom``); the number of messages.  The
    parts are removed once the bag is closed (``remove``)."""
    from lyapgrid.bag_writer import BagWriter
    run_dir = Path(run_dir)
    parts = parts_dir(run_dir)
    bag = run_dir / "bag"
    tmp = run_dir / ".merging"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    work = tmp / "bag"                        # same folder name: the storage file is bag.mcap / bag.db3
    w = BagWriter(work, storage=storage, checkpoint_s=1e9)
    conns, n = {}, 0
    try:
        for topic, msgtype, ts, raw in iter_parts(parts):
            c = conns.get((topic, msgtype))
            if c is None:
                c = conns[(topic, msgtype)] = w.add_connection(topic, msgtype)
            w.write(c, ts, raw)
            n += 1
        w.close(dict(custom))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if bag.exists():
        shutil.rmtree(bag)
    work.rename(bag)
    shutil.rmtree(tmp, ignore_errors=True)
    if remove:
        shutil.rmtree(parts, ignore_errors=True)
    return n


# ---------------------------------------------------------------------------- several hosts
class MergeError(ValueError):
    """Sources that cannot be merged into one bag; one-line reason."""


def source_bags(src) -> list:
    """The bags one source holds: a run folder's parts (or its merged ``bag``), a ``parts`` folder, a
    bag folder."""
    p = Path(src)
    if not p.exists():
        raise MergeError(f"{src}: no such folder")
    if (p / PARTS).is_dir() and part_dirs(p / PARTS):
        return part_dirs(p / PARTS)
    if (p / "bag").is_dir():
        return [p / "bag"]
    if is_parts(p):
        return part_dirs(p)
    if any(p.glob("*.mcap")) or any(p.glob("*.db3")):
        return [p]
    raise MergeError(f"{src}: neither a run folder with bag parts or a bag, nor a bag")


def _part_info(d: Path) -> dict:
    import json
    from lyapgrid.bag_repair import read_metadata
    custom = dict((read_metadata(d) or {}).get("custom_data") or {})
    try:
        info = json.loads(custom.get("lyapgrid.part") or "{}")
    except ValueError:
        info = {}
    return {"custom": custom, "leads": bool(info.get("leads")), "run_id": custom.get("lyapgrid.run_id")}


def merge_hosts(sources, out_dir, storage: str = "mcap") -> dict:
    """One bag ``OUT/bag`` from the run folders of the hosts of one run (each host's ``parts``), in
    timestamp order (each host's wall clock: keep the hosts' clocks synchronised, e.g. NTP, for the
    order across hosts; the analysis goes by step numbers, not by timestamps).  The run's custom
    data (metadata, status) is the leading host's (the one that ran the simulator).  The sources are
    left as they are."""
    from lyapgrid.bag_reader import iter_raw
    from lyapgrid.bag_writer import BagWriter
    bags = []
    for s in sources:
        for d in source_bags(s):
            if d not in bags:
                bags.append(d)
    if not bags:
        raise MergeError("no bag parts to merge")
    launchers = [(d, _part_info(d)) for d in bags if d.name == LAUNCHER_PART]
    leaders = [(d, i) for d, i in launchers if i["leads"]]
    if len(leaders) > 1:
        raise MergeError(f"{len(leaders)} leading hosts' parts ({', '.join(str(d.parent.parent) for d, _ in leaders)}): "
                         "these are several runs")
    if not leaders:
        raise MergeError("no leading host's part among the sources (the run folder of the host that ran the "
                         "simulator, with its parts/launcher)")
    lead_dir, lead = leaders[0]
    others = {i["run_id"] for _, i in launchers if i["run_id"]} - {lead["run_id"]}
    if others:
        raise MergeError(f"parts of another run ({', '.join(sorted(others))}) among the sources; "
                         f"the leading host's run is {lead['run_id']}")
    out = Path(out_dir)
    bag = out / "bag"
    if bag.exists():
        raise MergeError(f"{bag} exists (merge into a new folder)")
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / ".merging"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    w = BagWriter(tmp / "bag", storage=storage, checkpoint_s=1e9)
    its = [((ts, i, topic, msgtype, raw) for topic, msgtype, ts, raw in iter_raw(d)) for i, d in enumerate(bags)]
    conns, n, counts = {}, 0, {}
    try:
        for ts, _, topic, msgtype, raw in heapq.merge(*its, key=lambda x: (x[0], x[1])):
            c = conns.get((topic, msgtype))
            if c is None:
                c = conns[(topic, msgtype)] = w.add_connection(topic, msgtype)
            w.write(c, ts, raw)
            n += 1
            counts[topic] = counts.get(topic, 0) + 1
        custom = dict(lead["custom"])
        import json
        custom["lyapgrid.merged_from"] = json.dumps([str(Path(s).resolve()) for s in sources])
        w.close(custom)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    (tmp / "bag").rename(bag)
    shutil.rmtree(tmp, ignore_errors=True)
    return {"bag": str(bag), "messages": n, "parts": len(bags), "topics": len(counts),
            "status": custom.get("lyapgrid.status"), "run_id": lead["run_id"]}
