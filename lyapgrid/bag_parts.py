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
