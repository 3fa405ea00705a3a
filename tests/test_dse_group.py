"""DSEBatch (dse_node/group.py): the batched filters of one process equal standalone LocalUKFs that
get the same frames, whatever frames go missing, arrive late or repeat."""
from __future__ import annotations

import numpy as np
import pytest

from dse_node import DSETuning, make_estimator, wrap_angle
from dse_node.group import DSEBatch, Frame
from machine_models.signals import LocalMeasurement


@pytest.fixture(scope="module")
def frames():
    """1.2 s of fault54 frames (PSS on true states, 1 % TVE), with efd and efd_start, and the contexts."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54"), "PSS", states="true", tve_pct=1.0, seed=3)
    out = []
    for _ in range(120):
        fr = sim.frame()
        es = sim.efd_interval_start()
        e = sim.plant.efd(sim.plant.X)
        out.append([Frame(fr.step, fr.t, complex(fr.V[i]), complex(fr.I[i]), float(e[i]),
                          None if es is None else float(es[i])) for i in range(16)])
        sim.apply(loop(fr, sim))
        sim.advance()
    return loop.ctx, out


def _filters(ctx):
    return [make_estimator(c, tuning=DSETuning(tve_pct=1.0)) for c in ctx]


def _reference(ctx, deliveries):
    """Standalone LocalUKFs, as per-node DSE nodes: each frame on arrival, a repeat or older step ignored."""
    ref, last, out = _filters(ctx), [-1] * 16, {}
    for i, fr in deliveries:
        if fr.step <= last[i]:
            continue
        es = fr.efd_start if fr.step == last[i] + 1 else None
        out[(i, fr.step)] = ref[i].update(LocalMeasurement(fr.step, fr.t, fr.V, fr.I), efd=fr.efd, efd_start=es)
        last[i] = fr.step
    return ref, out


def _run_batch(ctx, deliveries):
    """``deliveries``: (member, frame), or None where the node layer's timeout flushes the pending step."""
    b, last, out = DSEBatch(_filters(ctx)), [-1] * 16, {}
    for d in deliveries:
        if d is None:
            got = b.flush()
            assert got, "the timeout flushed nothing"
        elif d[1].step <= last[d[0]]:
            continue                          # the node answers these from its cache
        else:
            got = b.offer(*d)
        for j, est, fr in got:
            assert fr.step == est.step and (j, est.step) not in out, "an estimate published twice"
            out[(j, est.step)] = est
            last[j] = est.step
    got = b.flush()
    for j, est, _ in got:
        out[(j, est.step)] = est
    return b, out


def _compare(ref_out, out):
    assert set(out) == set(ref_out)
    worst = 0.0
    for key, r in ref_out.items():
        e = out[key]
        d = np.abs(np.asarray(r.x) - np.asarray(e.x))
        d[0] = abs(wrap_angle(r.x[0] - e.x[0]))
        worst = max(worst, float(d.max()), abs(r.Tm - e.Tm))
        assert r.valid == e.valid and r.t == e.t
    assert worst < 1e-11, worst


def test_complete_steps_are_one_bank_update_each(frames):
    ctx, F = frames
    deliveries = [(i, fr) for row in F for i, fr in enumerate(row)]
    b, out = _run_batch(ctx, deliveries)
    _, ref_out = _reference(ctx, deliveries)
    _compare(ref_out, out)
    assert b.n_batched == len(F) and b.n_single == 0 and b.n_rebuilds == 1


def test_missing_late_and_repeated_frames(frames):
    """G5's frame of step 30 never comes (the step is flushed when step 31 starts), G9's frame of step 50 is
    flushed by the timeout and comes afterwards, G2's frame of step 70 is sent twice, G12 misses steps 90-91."""
    ctx, F = frames
    deliveries, late = [], None
    for row in F:
        k = row[0].step
        for i, fr in enumerate(row):
            if (k == 30 and i == 4) or (k in (90, 91) and i == 11):
                continue
            if k == 50 and i == 8:
                late = (i, fr)
                continue
            deliveries.append((i, fr))
            if k == 70 and i == 1:
                deliveries.append((i, fr))
        if k == 50:
            deliveries += [None, late]        # the timeout, then G9's late frame
    b, out = _run_batch(ctx, deliveries)
    _, ref_out = _reference(ctx, [d for d in deliveries if d is not None])
    _compare(ref_out, out)
    assert (4, 30) not in out and (8, 50) in out and (11, 91) not in out
    # back to one bank update per step once the members are in step again
    assert b.n_incomplete == 4 and b.n_rebuilds >= 3 and b.n_batched >= len(F) - 12
    # a member that missed frames predicts over the longer interval, like a standalone filter:
    # its clock is that of its last frame, not advanced by the steps it did not see
    assert b.bank is not None and b.bank.filters[4].n_nonfinite == 0


def test_refuses_a_step_already_done_and_a_bad_member(frames):
    ctx, F = frames
    b = DSEBatch(_filters(ctx)[:2])
    assert b.offer(0, F[0][0]) == [] and b.waiting
    assert len(b.offer(1, F[0][1])) == 2 and not b.waiting
    with pytest.raises(ValueError, match="already been updated"):
        b.offer(0, F[0][0])
    with pytest.raises(IndexError):
        b.offer(2, F[1][2])
    with pytest.raises(RuntimeError):
        b.add(_filters(ctx)[2])
    assert b.flush() == []


def test_retune_of_a_member_equals_a_retuned_standalone_filter(frames):
    """A live tve_pct change (the DSE node's on-set callback): member G3 measures with 0.5 % from step 40
    on; the batch stays equal to standalone filters retuned at the same step, the others untouched."""
    from dataclasses import replace
    ctx, F = frames
    b = DSEBatch(_filters(ctx))
    ref = _filters(ctx)
    plain = _filters(ctx)[2]                   # G3 never retuned: the change must show
    worst, effect = 0.0, 0.0
    for row in F[:80]:
        k = row[0].step
        if k == 40:
            t = replace(ref[2].tuning, tve_pct=0.5)
            b.retune(2, t)
            ref[2].retune(t)
        got = {}
        for i, fr in enumerate(row):
            for j, est, _ in b.offer(i, fr):
                got[j] = est
        for i, fr in enumerate(row):
            r = ref[i].update(LocalMeasurement(fr.step, fr.t, fr.V, fr.I), efd=fr.efd,
                              efd_start=fr.efd_start if k > 0 else None)
            d = np.abs(np.asarray(r.x) - np.asarray(got[i].x))
            d[0] = abs(wrap_angle(r.x[0] - got[i].x[0]))
            worst = max(worst, float(d.max()))
            if i == 2:
                p = plain.update(LocalMeasurement(fr.step, fr.t, fr.V, fr.I), efd=fr.efd,
                                 efd_start=fr.efd_start if k > 0 else None)
                effect = max(effect, float(np.max(np.abs(np.asarray(p.x[1:]) - np.asarray(r.x[1:])))))
    assert worst < 1e-11, worst
    assert effect > 1e-9, "the retune changed nothing"
    assert b.n_rebuilds == 2 and b.filters[2].tuning.tve_pct == 0.5 and b.filters[3].tuning.tve_pct == 1.0
    assert ref[2].z_var == pytest.approx((0.5 / 100 / 3) ** 2)
    with pytest.raises(ValueError, match="cannot change"):
        ref[2].retune(replace(ref[2].tuning, substeps=2))
