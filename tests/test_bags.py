"""Bags a killed writer leaves (lyapgrid/bag_writer.py) and their repair (lyapgrid/bag_repair.py), without
ROS: a child process writes a bag with the recorder's writer and is killed with SIGKILL."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import msgs_schema as ms

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable

WRITER = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    import msgs_schema as ms
    from lyapgrid.bag_writer import BagWriter
    path, storage, n, checkpoint_at, every = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    w = BagWriter(path, storage=storage, checkpoint_s=1e9)
    w.custom["lyapgrid.metadata"] = '{"seed": 3}'
    pmu = w.add_connection(ms.pmu_topic(1), ms.ARRAY_TYPE)
    st = w.add_connection(ms.PLANT_STATE_TOPIC, ms.ARRAY_TYPE)
    for k in range(n):
        w.write(pmu, 10**9 + 10**7 * k, ms.encode_values_raw(ms.PMU, ms.pmu_values(k, 0.01 * k, 1 + 0.001j * k, 2 + 0j, 1.5)))
        w.write(st, 10**9 + 10**7 * k + 1, ms.encode_values_raw(ms.PLANT_STATE, {"step": k, "t": 0.01 * k,
                                                                                 "X": np.full(192, float(k))}))
        if k + 1 == checkpoint_at or every and (k + 1) % every == 0:
            w.checkpoint()
    os.kill(os.getpid(), signal.SIGKILL)
""")


def killed_bag(tmp_path, storage, n=1500, checkpoint_at=1000, every=0):
    """Killed after ``n`` steps; checkpoints after step ``checkpoint_at`` (and every ``every`` steps)."""
    bag = tmp_path / storage / "bag"
    r = subprocess.run([PY, "-c", WRITER, str(bag), storage, str(n), str(checkpoint_at), str(every)], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == -9, r.stderr
    return bag


def _steps(bag, topic):
    from lyapgrid.bag_reader import iter_raw
    return [int(ms.unpack_raw(ms.schema_for_topic(topic), raw)[0]) for t, _, _, raw in iter_raw(Path(bag)) if t == topic]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_killed_writer_leaves_a_bag_the_plain_reader_opens(tmp_path, storage):
    """Up to the last checkpoint (sqlite3: the last commit; MCAP: every chunk written out, here also
    the ones rosbags wrote by size after the checkpoint) with the plain rosbags reader; `bag repair`
    then closes it with every message recovered and the custom data kept."""
    from rosbags.rosbag2 import Reader
    from lyapgrid.bag_repair import inspect, read_metadata, repair
    bag = killed_bag(tmp_path, storage)
    st = inspect(bag)
    assert st.needs_repair and "provisional" in st.problem and st.status == "recording"
    with Reader(bag) as r:
        plain = [(c.topic, ts) for c, ts, _ in r.messages()]
    n_plain = sum(1 for t, _ in plain if t == ms.pmu_topic(1))
    assert n_plain >= 1000                             # nothing before the checkpoint is lost
    if storage == "sqlite3":
        assert n_plain == 1000                         # the uncommitted transaction is not in the file
    rep = repair(bag)
    assert rep["repaired"] and rep["messages"] == len(plain)
    assert not inspect(bag).needs_repair
    with Reader(bag) as r:
        assert sum(1 for _ in r.messages()) == len(plain)
    steps = _steps(bag, ms.PLANT_STATE_TOPIC)
    assert steps == list(range(len(steps))) and len(steps) >= 1000
    custom = read_metadata(bag)["custom_data"]
    assert json.loads(custom["lyapgrid.metadata"]) == {"seed": 3} and "bag repair" in custom["lyapgrid.status"]
    assert repair(bag) == {"bag": str(bag), "storage": storage, "was": "complete", "repaired": False}


def test_mcap_cut_inside_a_record_is_recovered(tmp_path):
    """An MCAP file cut at any byte (a kill while a chunk was being written): the plain reader refuses
    it (no footer); the tolerant scan reads every whole chunk before the cut, the repair writes them
    into a closed bag that the official mcap reader reads with its summary."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    from lyapgrid.bag_reader import read_bag
    from lyapgrid.bag_repair import inspect, repair, scan
    bag = killed_bag(tmp_path, "mcap", every=50)       # many chunks (one per checkpoint)
    f = bag / "bag.mcap"
    full = f.read_bytes()
    whole = scan(bag)
    n_whole = len(whole.messages)
    last = -1
    for frac in (0.93, 0.71, 0.52, 0.3):
        f.write_bytes(full[:int(len(full) * frac)])
        st = inspect(bag)
        assert st.needs_repair and "footer" in st.problem
        with pytest.raises(Exception):
            with Reader(bag) as r:
                list(r.messages())
        sc = scan(bag)
        assert 0 < len(sc.messages) < n_whole and sc.dropped_bytes > 0 and sc.note
        steps = _steps(bag, ms.pmu_topic(1))
        assert steps == list(range(len(steps)))        # a prefix, nothing out of order, no partial chunk
        assert last == -1 or len(steps) <= last
        last = len(steps)
    b = read_bag(bag)                                  # read as it is, before the repair
    assert len(b.pmu(1)["step"]) == last
    rep = repair(bag)
    assert rep["repaired"] and rep["dropped_bytes"] > 0
    with open(bag / "bag.mcap", "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary().statistics.message_count == rep["messages"]
        got = [(ch.topic, m.log_time) for _, ch, m in reader.iter_messages()]
    assert sum(1 for t, _ in got if t == ms.pmu_topic(1)) == last
    assert [t for _, t in got] == sorted(t for _, t in got)


def test_the_official_mcap_reader_reads_a_checkpointed_file(tmp_path):
    """Between checkpoints the file ends in a provisional footer without summary, which the MCAP format
    allows: the official reader scans it (here the killed writer's file, before any repair)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    bag = killed_bag(tmp_path, "mcap")
    with open(bag / "bag.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is None
        pmu = [(m.log_time, d) for _, ch, m, d in reader.iter_decoded_messages() if ch.topic == ms.pmu_topic(1)]
    assert len(pmu) >= 1000
    k = np.array([int(d.data[0]) for _, d in pmu])
    assert np.array_equal(k, np.arange(len(k)))
    assert pmu[10][1].data[ms.PMU.slices["V_im"]][0] == pytest.approx(0.01)


def test_bag_command_one_line_errors(tmp_path):
    r = subprocess.run([PY, "-m", "lyapgrid", "bag", "repair", str(tmp_path / "none")], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == f"lyapgrid bag: error: {tmp_path / 'none'}: no such bag folder"
    (tmp_path / "empty").mkdir()
    r = subprocess.run([PY, "-m", "lyapgrid", "bag", "info", str(tmp_path / "empty")], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not a rosbag2 bag" in r.stderr and len(r.stderr.strip().splitlines()) == 1
