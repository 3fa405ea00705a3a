"""Batched estimation for the DSE nodes that share one process (grouped and compact layouts).

Each DSE node still subscribes only to its own generator's frames and publishes only its own
estimate; what the nodes of one process share is the arithmetic.  :class:`DSEBatch` collects the
members' frames of one exchange step and, once every member's frame is in, steps all filters in
one :class:`dse_node.bank.UKFBank` pass (the same cycle as each member's LocalUKF, a bank of one; 0.35 ms
instead of 4.2 ms for 16 generators).  No ROS here: the node layer feeds frames in, publishes what
comes out and calls :meth:`DSEBatch.flush` when its short timer expires.

The rule that keeps every member's estimate what a standalone node's LocalUKF would give:
each member's filter sees exactly the sequence of its own frames, each once, in arrival order;
batching only groups updates that are the same cycle for every member.

* A complete step (every member's frame, one common t, every member last updated at the same
  step) is one bank update.
* Anything else is a straggler case and runs per member on the LocalUKF objects: a step flushed
  incomplete (a newer step's frame arrived, or the node layer's timeout passed), a frame that
  arrives after its step was flushed without it, and the first complete step after either (the
  members are then at different steps).  A member without its frame gets no update at all (its
  next frame predicts over the longer interval), as a LocalUKF that never got the frame: the
  bank's own "non-finite input = prediction only" would instead advance that member's clock,
  count a non-finite frame and predict in two pieces, which is not the same filter.
* Once all members have been updated at the same step again, the next complete step rebuilds
  the bank from the LocalUKF objects (0.25 ms).

Moving a member's state from the bank back to its LocalUKF (``UKFBank.write_back``) writes the
filter attributes the bank is built from; tests/test_dse_group.py checks the round trip is exact
against LocalUKF objects fed the same frames.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from machine_models.signals import LocalMeasurement


class Frame(NamedTuple):
    """One generator's PMU frame as the estimator needs it (``efd_start``: None = not known)."""
    step: int
    t: float
    V: complex
    I: complex
    efd: float
    efd_start: float | None = None


class DSEBatch:
    """The filters of the DSE members of one process, stepped together when a step is complete.

    ``offer(i, frame)`` and ``flush()`` return ``[(i, LocalEstimate, Frame), ...]``: the estimates that
    are ready, with the frames they answer, for the node layer to publish.  A frame for a step member ``i`` has already been
    updated at is refused (ValueError): answering a retransmission from the cache is the node's job.
    """

    def __init__(self, filters=()):
        self.filters = []                 # the members' LocalUKF objects (current while bank is None)
        self.bank = None
        self.last_step = []
        self.pending_step = None
        self.pending = {}                 # member -> Frame for pending_step
        self.n_batched = 0                # complete steps done as one bank update
        self.n_single = 0                 # member updates done on a LocalUKF (straggler rule)
        self.n_incomplete = 0             # steps flushed without every member's frame
        self.n_rebuilds = 0
        for f in filters:
            self.add(f)

    def add(self, filt) -> int:
        """Add a member's LocalUKF (before the first frame); returns its member index."""
        if self.bank is not None or any(s >= 0 for s in self.last_step) or self.pending:
            raise RuntimeError("DSEBatch: members are added before the first frame")
        self.filters.append(filt)
        self.last_step.append(-1)
        return len(self.filters) - 1

    def __len__(self):
        return len(self.filters)

    @property
    def waiting(self) -> bool:
        """True while a step is pending (some, not all, members' frames in)."""
        return bool(self.pending)

    def offer(self, i: int, fr: Frame) -> list:
        if not 0 <= i < len(self.filters):
            raise IndexError(f"DSEBatch: no member {i} (members 0..{len(self.filters) - 1})")
        k = int(fr.step)
        if k <= self.last_step[i]:
            raise ValueError(f"DSEBatch: member {i} has already been updated at step {self.last_step[i]} >= {k}")
        out = []
        if self.pending_step is not None and k > self.pending_step:
            out += self.flush()               # a newer step: the pending one will not complete
        if k < self.pending_step if self.pending_step is not None else k <= max(self.last_step):
            # a late frame of a step already flushed (or older than the pending one): on its own, now
            if i not in self.pending:         # (if its newer frame is pending, this one is stale)
                out.append(self._single(i, fr))
            return out
        if i in self.pending:
            return out                        # the same frame again before the step was answered
        self.pending[i] = fr
        self.pending_step = k
        if len(self.pending) == len(self.filters):
            out += self.flush()
        return out

    def flush(self) -> list:
        """Estimate the pending step for the members whose frame is in (all: one bank update)."""
        frames, self.pending, self.pending_step = self.pending, {}, None
        if not frames:
            return []
        G = len(self.filters)
        first = next(iter(frames.values()))
        if (len(frames) == G and len(set(self.last_step)) == 1
                and all(fr.t == first.t for fr in frames.values())):
            return self._batched([frames[i] for i in range(G)])
        if len(frames) < G:
            self.n_incomplete += 1
        return [self._single(i, frames[i]) for i in sorted(frames)]

    def retune(self, i: int, tuning):
        """Member ``i``'s filter measures with ``tuning`` from its next frame on
        (:meth:`dse_node.ukf.LocalUKF.retune`); the bank is rebuilt from the filters at the next
        complete step, so the member stays what its own LocalUKF would give."""
        if self.bank is not None:
            self.bank.write_back(self.filters)
            self.bank = None
        self.filters[i].retune(tuning)

    # ------------------------------------------------------------------ the two paths
    def _batched(self, frs) -> list:
        if self.bank is None:
            from .bank import UKFBank
            self.bank = UKFBank(self.filters)
            self.n_rebuilds += 1
        k, t = frs[0].step, frs[0].t
        consecutive = k == self.last_step[0] + 1
        V = np.array([f.V for f in frs], dtype=complex)
        I = np.array([f.I for f in frs], dtype=complex)
        efd = np.array([f.efd for f in frs], dtype=float)
        es = None
        if consecutive and all(f.efd_start is not None for f in frs):
            es = np.array([f.efd_start for f in frs], dtype=float)
        elif consecutive:
            es = np.array([np.nan if f.efd_start is None else f.efd_start for f in frs], dtype=float)
        ests = self.bank.estimates(k, t, V, I, efd, es)
        self.last_step = [k] * len(frs)
        self.n_batched += 1
        return [(i, e, f) for i, (e, f) in enumerate(zip(ests, frs))]

    def _single(self, i, fr) -> tuple:
        if self.bank is not None:
            self.bank.write_back(self.filters)
            self.bank = None
        k = int(fr.step)
        es = fr.efd_start if k == self.last_step[i] + 1 else None
        est = self.filters[i].update(LocalMeasurement(k, fr.t, fr.V, fr.I), efd=fr.efd, efd_start=es)
        self.last_step[i] = k
        self.n_single += 1
        return i, est, fr
