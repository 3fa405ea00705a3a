"""The simulator's exchange protocol, without DDS: when to publish a frame, how long to wait for the
16 commands, when to re-send a frame, when a generator falls back to its AVR, what is applied.

The node (``grid_sim_node.node.SimNode``) owns the transport and the simulation; it asks
:meth:`ExchangeScheduler.poll` what to do next, with the current wall time, and does it:

* ``Action("publish")``: publish step k's frame, then call :meth:`published`;
* ``Action("wait", timeout)``: serve callbacks for at most ``timeout`` s (commands arrive through
  :meth:`offer`), then poll again;
* ``Action("retransmit", gens=[...])``: re-send those generators' frame of this step;
* ``Action("apply")``: the step's commands are settled: apply :meth:`applied` (one command or None =
  AVR per generator) and advance the plant, then :meth:`next_step`;
* ``Action("stop")``: a stop was requested before this step.

Modes:

* ``lockstep``: step k+1 starts only when every command for step k is in.  A missing answer is
  retransmitted for every ``retransmit_s``; a generator that has not answered after
  ``command_timeout_s`` (step 0: at least ``first_step_timeout_s``, links between other nodes may
  still be matching) falls back to its AVR (event ``fallback``) and is not waited for any more; a
  command for the current step from it later ends the fallback (event ``recovered``).
* ``realtime``: step k's frame is due at t0 + k*T; its commands are awaited until t0 + (k +
  ``deadline_frac``)*T (the tick's deadline, also when the frame went out late), then the latest command of each generator is applied (the missing ones counted
  late); a generator without any command for ``command_timeout_s`` falls back to its AVR, and comes
  back with the first command that answers a frame published after its fallback (over a link slower
  than T, no command is ever for the current step: requiring one would keep it on its AVR for good).
  With ``handshake`` (the simulator node's default), step 0 is settled as in lock-step (every
  generator answers, retransmitting, for at most ``first_step_timeout_s``) and, if step 1's tick has
  passed by the time it comes, the clock restarts with step 1 due then: real time begins once
  every PMU -> estimator -> controller -> simulator path has carried a message, instead of counting
  the seconds in which DDS is still matching the links between the other nodes as late commands.

Pause (``pause()`` / ``resume()``) takes effect at the next step boundary; real time restarts from
the moment of the resume.  Events for the node to publish collect in ``events`` as (kind, fields).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MODES = ("lockstep", "realtime")
LOCKSTEP_POLL_S = 0.02        # how long the node waits between checks while commands are missing
REALTIME_POLL_S = 0.002
PRE_FRAME_POLL_S = 0.005      # real time: waiting for the next frame instant
PAUSE_POLL_S = 0.02


@dataclass
class Action:
    kind: str                        # publish | wait | retransmit | apply | stop
    timeout: float = 0.0             # wait: at most this long (s)
    gens: list = field(default_factory=list)   # retransmit: generator indices (0-based)


class ExchangeScheduler:
    """State of the exchange protocol of one run: the latest command of each generator, fallbacks,
    counters.  Pure Python; the wall time is always passed in (``now``, seconds)."""

    def __init__(self, n: int, T: float, mode: str = "lockstep", command_timeout_s: float = 1.0,
                 retransmit_s: float = 0.25, deadline_frac: float = 0.9, first_step_timeout_s: float = 10.0,
                 handshake: bool = False, gens=None):
        if mode not in MODES:
            raise ValueError(f"unknown exchange mode {mode!r}; choose {' or '.join(MODES)}")
        if not (T > 0 and command_timeout_s > 0 and retransmit_s > 0 and 0 < deadline_frac <= 1):
            raise ValueError("exchange: T, command_timeout_s and retransmit_s must be > 0, deadline_frac in (0, 1]")
        self.n, self.T, self.mode = int(n), float(T), mode
        self.gens = list(gens) if gens is not None else list(range(1, self.n + 1))   # names in events
        self.realtime = mode == "realtime"
        self.timeout, self.retransmit_s = float(command_timeout_s), float(retransmit_s)
        self.deadline_frac, self.first_step_timeout_s = float(deadline_frac), float(first_step_timeout_s)
        self.handshake = bool(handshake) and self.realtime
        self._handshake_s = None                 # set when step 0 was settled by the handshake
        self.latest = [None] * self.n            # latest accepted command per generator (has .step)
        self.latest_wall = [None] * self.n       # wall time it arrived
        self.fallback = np.zeros(self.n, dtype=bool)
        self.fallback_step = [None] * self.n     # the step at which each generator fell back
        self.events: list = []
        self.n_late = self.n_missing = self.n_retransmit = self.n_fallback_events = self.n_future = 0
        self.t0 = None
        self.k = -1                              # the step whose commands are being collected
        self.phase = "idle"                      # idle | before | collecting | settled
        self.paused = self._pause_reported = False
        self.stop_requested = False

    # ------------------------------------------------------------------ run control
    def start(self, now: float):
        self.t0 = now

    def pause(self):
        self.paused = True

    def resume(self):
        self.paused = False

    def stop(self):
        self.stop_requested = True

    def next_step(self, k: int):
        """Step ``k`` comes next (its frame not yet published)."""
        self.k, self.phase = int(k), "before"

    def due(self, k: int) -> float | None:
        """Wall time at which step k's frame is due (real time), else None."""
        return self.t0 + k * self.T if self.realtime else None

    # ------------------------------------------------------------------ commands
    def offer(self, i: int, cmd, now: float) -> str | None:
        """A valid command from generator ``i`` (0-based) arrived.  Returns why it is refused (a
        command for a step the simulator has not reached), or None.  An older command than the
        latest one is ignored (a repeat answering a retransmission)."""
        if cmd.step > self.k:
            self.n_future += 1
            return f"command for step {cmd.step} while at step {self.k}"
        prev = self.latest[i]
        if prev is None or cmd.step > prev.step:
            self.latest[i], self.latest_wall[i] = cmd, now
        return None

    def have(self, i: int, k: int | None = None) -> bool:
        d = self.latest[i]
        return d is not None and d.step == (self.k if k is None else k)

    def applied(self) -> list:
        """Per generator: the command to apply now, or None (AVR: no command yet, or fallen back)."""
        return [None if self.fallback[i] else self.latest[i] for i in range(self.n)]

    # ------------------------------------------------------------------ the protocol
    def published(self, now: float):
        """Step k's frame went out at ``now``."""
        self.ts = self.last_tx = now
        self.waiting = [i for i in range(self.n) if not self.fallback[i]]
        self.phase = "collecting"

    def poll(self, now: float) -> Action:
        if self.phase == "before":
            return self._before(now)
        if self.phase == "collecting":
            if self.handshake and self.k == 0:
                return self._handshake(now)
            return self._collect_realtime(now) if self.realtime else self._collect_lockstep(now)
        if self.phase == "settled":
            return Action("apply")
        raise RuntimeError(f"ExchangeScheduler.poll in phase {self.phase!r}: call next_step(k) first")

    def _before(self, now):
        if self.paused and not self.stop_requested:
            if not self._pause_reported:
                self._pause_reported = True
                self.events.append(("paused", {"at_step": self.k}))
            return Action("wait", PAUSE_POLL_S)
        if self._pause_reported:
            self._pause_reported = False
            self.events.append(("resumed", {"at_step": self.k}))
            if self.realtime:                    # real time restarts from now
                self.t0 = now - self.k * self.T
        if self.stop_requested:
            return Action("stop")
        if self.realtime:
            if self._handshake_s is not None and self.k == 1:
                self._start_after_handshake(now)
            tick = self.due(self.k)
            if now < tick:
                return Action("wait", max(0.0, min(PRE_FRAME_POLL_S, tick - now)))
        return Action("publish")

    def _handshake(self, now):
        a = self._collect_lockstep(now)
        if a.kind == "apply":
            self._handshake_s = now - self.ts
        return a

    def _start_after_handshake(self, now):
        """Step 1 after the handshake: if its tick has passed (step 0 waited for the links, and the
        first apply and plant step pay one-off costs), the clock restarts with step 1 due now."""
        hs, self._handshake_s = self._handshake_s, None
        if now > self.due(1):
            self.t0 = now - self.T
            self.events.append(("realtime_start", {
                "handshake_s": hs,
                "text": f"real time starts after the step-0 handshake ({1e3 * hs:.0f} ms: every "
                        "generator's path answered)"}))

    def _collect_lockstep(self, now):
        k = self.k
        missing = [i for i in self.waiting if not self.have(i)]
        if missing and not self.stop_requested:
            grace = self.timeout if k > 0 else max(self.timeout, self.first_step_timeout_s)
            if now - self.ts > grace:
                for i in missing:
                    self.n_missing += 1
                    self._set_fallback(i, f"lock-step timeout {self.timeout:g} s")
            elif now - self.last_tx > self.retransmit_s:
                self.last_tx = now
                self.n_retransmit += len(missing)
                return Action("retransmit", gens=missing)
            else:
                return Action("wait", LOCKSTEP_POLL_S)
        for i in range(self.n):                  # a fallen-back generator answered this step: back in
            if self.fallback[i] and i not in self.waiting and self.have(i):
                self._clear_fallback(i)
        self.phase = "settled"
        return Action("apply")

    def _collect_realtime(self, now):
        # the deadline is the tick's, not the publication's: a frame that went out late (the step before
        # overran) gets less time, so the loop keeps to the wall clock instead of drifting behind it
        deadline = self.due(self.k) + self.deadline_frac * self.T
        if now < deadline and not all(self.have(i) for i in range(self.n)):
            return Action("wait", max(0.0, min(REALTIME_POLL_S, deadline - now)))
        grace = max(self.timeout, self.first_step_timeout_s)       # start-up: links still matching
        for i in range(self.n):
            if self.have(i):
                self._clear_fallback(i)
                continue
            d = self.latest[i]
            if self.fallback[i] and d is not None and d.step > self.fallback_step[i]:
                self._clear_fallback(i)                            # answering frames sent after the fallback
            self.n_late += 1
            lw = self.latest_wall[i]
            if lw is None and now - self.t0 > grace or lw is not None and now - lw > self.timeout:
                self._set_fallback(i, f"nothing for {self.timeout:g} s")
            if lw is None:
                self.n_missing += 1
        self.phase = "settled"
        return Action("apply")

    def _set_fallback(self, i, why):
        if not self.fallback[i]:
            self.fallback[i] = True
            self.fallback_step[i] = self.k
            self.n_fallback_events += 1
            g = self.gens[i]
            self.events.append(("fallback", {"gen": g, "reason": why,
                                             "text": f"G{g:02d}: no command for step {self.k} ({why}); "
                                                     "falling back to its AVR"}))

    def _clear_fallback(self, i):
        if self.fallback[i]:
            self.fallback[i] = False
            g = self.gens[i]
            self.events.append(("recovered", {"gen": g,
                                              "text": f"G{g:02d}: commands back at step {self.k}; "
                                                      "AVR fallback ended"}))

    def drain_events(self) -> list:
        ev, self.events = self.events, []
        return ev


def excitation_commands(applied: list):
    """The settled commands (:meth:`ExchangeScheduler.applied`: a command or None = AVR per generator)
    as the simulation's ExcitationCommands (AVR: vss 0, no direct Efd, PSS off)."""
    from .simulation import ExcitationCommands
    n = len(applied)
    vss, direct, efd, pss = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n), np.zeros(n, dtype=bool)
    for i, cmd in enumerate(applied):
        if cmd is None:
            continue
        if cmd.mode == "efd":
            direct[i], efd[i] = True, cmd.value
        elif cmd.mode == "pss":
            pss[i] = True
        else:
            vss[i] = cmd.value
    return ExcitationCommands(vss=vss, efd_direct=direct, efd_cmd=efd, pss_on=pss)
