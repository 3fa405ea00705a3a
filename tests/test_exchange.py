"""The simulator's exchange protocol (grid_sim_node.exchange.ExchangeScheduler), without DDS: the wall
time is passed in, commands are offered by hand, and every decision is checked."""
from __future__ import annotations

import pytest

from grid_sim_node.exchange import ExchangeScheduler
from machine_models.signals import LocalCommand

N, T = 16, 0.01


def cmd(step, value=0.0, law="LYPF1"):
    return LocalCommand(step=step, mode="vss", value=value, law=law)


def publish(s, k, now):
    s.next_step(k)
    a = s.poll(now)
    assert a.kind == "publish", a
    s.published(now)


def answer(s, k, now, gens=range(N), value=lambda i, k: 0.001 * (k + 1) * (i + 1)):
    for i in gens:
        assert s.offer(i, cmd(k, value(i, k)), now) is None


def lockstep(**kw):
    return ExchangeScheduler(N, T, "lockstep", command_timeout_s=kw.get("timeout", 1.0), retransmit_s=0.25,
                             first_step_timeout_s=kw.get("first", 10.0))


def test_lockstep_does_not_advance_without_every_command():
    """Step 1 with G16's command missing: the step is never settled before the timeout (retransmits
    for G16 only), G16's stale step-0 command is never applied, and after the timeout G16 is on its AVR."""
    s = lockstep()
    s.start(0.0)
    publish(s, 0, 0.0)
    answer(s, 0, 0.001)
    assert s.poll(0.002).kind == "apply"
    assert [c.step for c in s.applied()] == [0] * N
    publish(s, 1, 1.0)
    answer(s, 1, 1.001, gens=range(N - 1))
    seen = []
    for t in (1.01, 1.2, 1.26, 1.3, 1.52, 1.9, 1.99):
        a = s.poll(t)
        seen.append(a.kind)
        if a.kind == "retransmit":
            assert a.gens == [N - 1]
    assert "apply" not in seen and seen.count("retransmit") == 3 and s.n_retransmit == 3
    assert not s.drain_events()
    a = s.poll(2.01)
    assert a.kind == "apply"
    applied = s.applied()
    assert applied[N - 1] is None, "a stale command was applied"
    assert all(c.step == 1 for c in applied[:N - 1])
    ev = s.drain_events()
    assert [k for k, _ in ev] == ["fallback"] and ev[0][1]["gen"] == N and s.n_missing == 1
    assert s.fallback[N - 1] and s.n_fallback_events == 1


def test_lockstep_applies_each_steps_own_command():
    """A law whose command changes every step: what is applied at step k is step k's command."""
    s = lockstep()
    s.start(0.0)
    for k in range(5):
        publish(s, k, k * 0.1)
        for i in reversed(range(N)):             # any arrival order
            s.offer(i, cmd(k, 0.01 * k + i), k * 0.1 + 0.001)
            if i:
                assert s.poll(k * 0.1 + 0.002).kind == "wait"
        assert s.poll(k * 0.1 + 0.003).kind == "apply"
        assert [(c.step, c.value) for c in s.applied()] == [(k, 0.01 * k + i) for i in range(N)]


def test_lockstep_step0_grace_and_recovery():
    s = lockstep(timeout=0.5, first=3.0)
    s.start(0.0)
    publish(s, 0, 0.0)
    answer(s, 0, 0.1, gens=range(1, N))
    assert s.poll(2.9).kind in ("wait", "retransmit")        # step 0: the longer grace
    assert s.poll(3.01).kind == "apply" and s.fallback[0]
    s.drain_events()
    publish(s, 1, 3.1)                                        # G1 is not waited for any more
    answer(s, 1, 3.11, gens=range(1, N))
    assert s.poll(3.12).kind == "apply" and s.applied()[0] is None
    publish(s, 2, 3.2)
    answer(s, 2, 3.21)                                        # G1 answers step 2: back in
    assert s.poll(3.22).kind == "apply"
    assert [k for k, _ in s.drain_events()] == ["recovered"]
    assert not s.fallback[0] and s.applied()[0].step == 2


def test_future_and_repeated_commands():
    s = lockstep()
    s.start(0.0)
    publish(s, 0, 0.0)
    assert "step 5" in s.offer(3, cmd(5), 0.0) and s.n_future == 1
    answer(s, 0, 0.01)
    s.poll(0.02)
    publish(s, 1, 0.1)
    answer(s, 1, 0.11)
    assert s.offer(3, cmd(0, 99.0), 0.12) is None            # an old repeat: ignored
    assert s.poll(0.13).kind == "apply" and s.applied()[3].step == 1 and s.applied()[3].value != 99.0


def test_realtime_pacing_deadline_and_fallback():
    s = ExchangeScheduler(N, 0.02, "realtime", command_timeout_s=0.2, deadline_frac=0.9, first_step_timeout_s=0.5)
    s.start(10.0)
    s.next_step(0)
    assert s.poll(10.0).kind == "publish"
    s.published(10.0)
    answer(s, 0, 10.005)
    assert s.poll(10.006).kind == "apply" and s.n_late == 0
    s.next_step(1)
    a = s.poll(10.01)
    assert a.kind == "wait" and a.timeout == pytest.approx(0.005)    # the frame is due at t0 + T
    assert s.poll(10.02).kind == "publish"
    s.published(10.02)
    answer(s, 1, 10.025, gens=range(N - 1))
    assert s.poll(10.03).kind == "wait"                      # deadline 0.9 T after the frame
    assert s.poll(10.0381).kind == "apply"
    assert s.n_late == 1 and s.applied()[N - 1].step == 0     # the latest command of G16, counted late
    assert not s.fallback[N - 1]
    for k in range(2, 14):                                    # G16 silent for more than 0.2 s: AVR
        s.next_step(k)
        assert s.poll(10.0 + k * 0.02).kind == "publish"
        s.published(10.0 + k * 0.02)
        answer(s, k, 10.0 + k * 0.02 + 0.001, gens=range(N - 1))
        s.poll(10.0 + k * 0.02 + 0.019)
    assert s.fallback[N - 1] and s.applied()[N - 1] is None
    assert [k for k, _ in s.drain_events()] == ["fallback"]


def test_realtime_deadline_is_the_ticks():
    """A frame that goes out late (the step before overran) is waited for until its tick's deadline,
    t0 + (k + 0.9) T, not 0.9 T after it went out: the loop keeps to the wall clock."""
    s = ExchangeScheduler(N, 0.02, "realtime", command_timeout_s=5.0, deadline_frac=0.9, first_step_timeout_s=5.0)
    s.start(0.0)
    s.next_step(3)
    assert s.poll(0.07).kind == "publish"                     # due at 0.06, 10 ms late
    s.published(0.07)
    assert s.poll(0.0779).kind == "wait"
    assert s.poll(0.0781).kind == "apply" and s.n_late == N   # 0.06 + 0.018, not 0.07 + 0.018
    s.next_step(4)
    assert s.poll(0.0785).kind == "wait"                      # due at 0.08
    assert s.poll(0.085).kind == "publish"
    s.published(0.085)
    answer(s, 4, 0.0951, gens=range(N - 1))
    assert s.poll(0.0975).kind == "wait" and s.poll(0.0985).kind == "apply" and s.n_late == N + 1


def test_realtime_recovery_over_a_link_slower_than_T():
    """Commands that always arrive two steps late: a generator that fell back (nothing for 0.2 s) comes
    back with the first command answering a frame sent after its fallback, not only with one for the
    current step (which a link slower than T never delivers)."""
    s = ExchangeScheduler(N, 0.02, "realtime", command_timeout_s=0.2, deadline_frac=0.9, first_step_timeout_s=0.5)
    s.start(0.0)
    g = N - 1
    for k in range(40):
        s.next_step(k)
        assert s.poll(k * 0.02).kind == "publish"
        s.published(k * 0.02)
        answer(s, k, k * 0.02 + 0.001, gens=range(N if k == 0 else N - 1))   # G16 silent after step 0
        if k >= 30:                                           # G16 answers again, two steps late
            assert s.offer(g, cmd(k - 2, 0.5), k * 0.02 + 0.002) is None
        assert s.poll(k * 0.02 + 0.019).kind == "apply"
        if k == 29:
            assert s.fallback[g] and s.applied()[g] is None
            fell = s.fallback_step[g]
        if k == 30:                                           # step 28's answer is older than the fallback
            assert s.fallback[g] == (28 <= fell)
    assert not s.fallback[g] and s.applied()[g].step == 37
    kinds = [k for k, _ in s.drain_events()]
    assert kinds == ["fallback", "recovered"]


def test_pause_resume_and_stop():
    s = ExchangeScheduler(N, 0.02, "realtime", command_timeout_s=5.0, first_step_timeout_s=5.0)
    s.start(0.0)
    s.pause()
    s.next_step(3)
    assert s.poll(0.06).kind == "wait" and s.poll(5.0).kind == "wait"
    assert [k for k, _ in s.drain_events()] == ["paused"]
    s.resume()
    assert s.poll(7.0).kind == "publish"                      # real time restarts from the resume
    assert [k for k, _ in s.drain_events()] == ["resumed"]
    assert s.due(4) == pytest.approx(7.02)
    s.published(7.0)
    s.stop()
    s.poll(7.019)
    s.next_step(4)
    assert s.poll(7.02).kind == "stop"
    ls = lockstep()
    ls.start(0.0)
    publish(ls, 0, 0.0)
    ls.stop()                                                 # a stop while waiting settles the step
    assert ls.poll(0.01).kind == "apply"


def test_bad_settings_refused():
    with pytest.raises(ValueError, match="mode"):
        ExchangeScheduler(N, T, "sometimes")
    with pytest.raises(ValueError):
        ExchangeScheduler(N, 0.0)


def test_realtime_handshake_starts_the_clock_when_every_path_answered():
    """With ``handshake``, step 0 is settled as in lock-step (retransmitting to the silent generators),
    and the clock restarts from its end: the start-up, while DDS still matches links, costs no late
    commands; afterwards the pacing is the real-time one."""
    s = ExchangeScheduler(N, 0.02, "realtime", command_timeout_s=0.2, deadline_frac=0.9, first_step_timeout_s=5.0,
                          handshake=True)
    s.start(0.0)
    publish(s, 0, 0.0)
    answer(s, 0, 0.005, gens=range(N - 1))
    assert s.poll(0.1).kind == "wait"                          # past the real-time deadline: still waiting
    a = s.poll(0.3)
    assert a.kind == "retransmit" and a.gens == [N - 1]
    answer(s, 0, 1.0, gens=[N - 1])
    assert s.poll(1.0).kind == "apply" and s.n_late == 0 and s.n_missing == 0 and not s.fallback.any()
    assert s.drain_events() == []
    s.next_step(1)                                             # the first plant step took 30 ms
    assert s.poll(1.03).kind == "publish" and s.due(1) == pytest.approx(1.03)   # step 1 due when it came
    ev = s.drain_events()
    assert [k for k, _ in ev] == ["realtime_start"] and ev[0][1]["handshake_s"] == pytest.approx(1.0)
    s.published(s.due(1))
    answer(s, 1, s.due(1) + 0.001, gens=range(N - 1))
    assert s.poll(s.due(1) + 0.0181).kind == "apply" and s.n_late == 1   # from step 1 on: real time
    # a generator that never answers step 0 falls back after first_step_timeout_s, and the run goes on
    s = ExchangeScheduler(N, 0.02, "realtime", command_timeout_s=0.2, first_step_timeout_s=0.5, handshake=True)
    s.start(0.0)
    publish(s, 0, 0.0)
    answer(s, 0, 0.001, gens=range(N - 1))
    assert s.poll(0.4).kind in ("wait", "retransmit") and s.poll(0.51).kind == "apply" and s.fallback[N - 1]
    # without the handshake (in-process link studies), step 0 is a real-time step like any other
    s = ExchangeScheduler(N, 0.02, "realtime", command_timeout_s=0.2, first_step_timeout_s=0.5)
    s.start(0.0)
    publish(s, 0, 0.0)
    assert s.poll(0.0181).kind == "apply" and s.n_late == N
