"""The learning variants of tractionlab.control.ilc: the Q-filtered learning and the learning lead.

The Q-filter is checked against the closed form of its frequency response (a Butterworth of
the bilinear transform, applied forward and backward: ``|H|^2``, no phase), not against the
scipy calls it is made of; the lead against an exact shift of the plain CILC's update.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import tractionlab as tl

DT = 0.005
N = 4000  # 20 s at 5 ms
T = DT * np.arange(N + 1)
MID = slice(800, 3200)  # 4 s from each end: the forward-backward filter's start-up has died out


def _learn_once(ctl, errors, u_b=None):
    n = errors.shape[-2] - 1
    memory = ctl.init_memory(n, errors.shape[-1], 1, errors.shape[:-2])
    return ctl.learn(memory, errors, np.zeros((*errors.shape[:-2], n, 1)) if u_b is None else u_b)


def _on_velocity(signal):
    """Errors whose second output (gamma_dot) is ``signal``: with ``L = [0, 1]``, ``u_f(k) = signal(k + 1)``."""
    e = np.zeros((*signal.shape[:-1], signal.shape[-1], 2))
    e[..., 1] = signal
    return e


def _butterworth_zero_phase_gain(f, cutoff, order):
    """``|H(f)|^2`` of a digital Butterworth low-pass (bilinear transform, prewarped at ``cutoff``)."""
    return 1.0 / (1.0 + (math.tan(math.pi * f * DT) / math.tan(math.pi * cutoff * DT)) ** (2 * order))


def _sine_and_cosine_parts(u, f):
    """Least-squares amplitudes of ``sin`` and ``cos`` at ``f`` over the middle of the trial (u(k) at t(k + 1))."""
    t = T[1:][MID]
    basis = np.column_stack([np.sin(2 * math.pi * f * t), np.cos(2 * math.pi * f * t)])
    (s, c), *_ = np.linalg.lstsq(basis, u[MID], rcond=None)
    return s, c


# ---------------------------------------------------------------------------------------- the Q-filter
def test_the_q_filter_keeps_the_slow_and_removes_the_fast() -> None:
    cilc = tl.CILC(L=np.array([[0.0, 1.0]]), lam=0.0)
    q = tl.QFilteredLearning(cilc, 2.0, DT)
    slow = _on_velocity(np.sin(2 * math.pi * 0.1 * T))
    fast = _on_velocity(np.sin(2 * math.pi * 40.0 * T))
    mid = slice(400, 3600)  # away from the ends (the filter's start-up)
    np.testing.assert_allclose(_learn_once(q, slow).u_f[mid], _learn_once(cilc, slow).u_f[mid], atol=1e-3)
    assert np.abs(_learn_once(q, fast).u_f[mid]).max() < 1e-3 * np.abs(_learn_once(cilc, fast).u_f[mid]).max()


@pytest.mark.parametrize("order", [1, 2, 4])
@pytest.mark.parametrize("ratio", [0.25, 0.5, 1.0, 2.0, 3.0])
def test_the_q_filter_has_the_zero_phase_butterworth_response(order, ratio) -> None:
    cutoff = 2.0
    f = ratio * cutoff
    q = tl.QFilteredLearning(tl.CILC(L=np.array([[0.0, 1.0]]), lam=0.0), cutoff, DT, order=order)
    u_f = _learn_once(q, _on_velocity(np.sin(2 * math.pi * f * T))).u_f[:, 0]
    s, c = _sine_and_cosine_parts(u_f, f)
    assert s == pytest.approx(_butterworth_zero_phase_gain(f, cutoff, order), abs=1e-6)
    assert abs(c) < 1e-6  # forward and backward: no phase lag
    if ratio == 1.0:
        assert s == pytest.approx(0.5, abs=1e-9)  # -6 dB at the cut-off, whatever the order


def test_a_frozen_feedforward_is_not_filtered_again_and_a_batch_is_its_elements() -> None:
    guard = tl.LearningGuard(patience=1)
    cilc = tl.CILC(L=np.array([[0.0, 1.0]]), lam=0.0, guard=guard)
    q = tl.QFilteredLearning(cilc, 2.0, DT)
    rng = np.random.default_rng(7)
    errors = _on_velocity(rng.normal(size=(3, N + 1)))
    fresh = q.init_memory(N, 2, 1, (3,))
    u_f0 = rng.normal(size=(3, N, 1))
    memory = tl.LearningMemory(u_f=u_f0, e_prev=fresh.e_prev, u_b_prev=fresh.u_b_prev,
                               stopped=np.array([True, False, False]))  # fmt: skip
    u_b = np.zeros((3, N, 1))
    out = q.learn(memory, errors, u_b)
    plain = cilc.learn(memory, errors, u_b)
    np.testing.assert_array_equal(out.u_f[0], plain.u_f[0])  # stopped: the guard's best, as it is
    assert np.abs(out.u_f[1] - plain.u_f[1]).max() > 0.1  # learning: filtered
    for i in (1, 2):
        one = tl.LearningMemory(u_f=u_f0[i], e_prev=fresh.e_prev[i], u_b_prev=fresh.u_b_prev[i])
        np.testing.assert_allclose(out.u_f[i], q.learn(one, errors[i], u_b[i]).u_f, rtol=0, atol=1e-13)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"cutoff": 100.0}, "q_filter.cutoff"), ({"cutoff": 0.0}, "q_filter.cutoff"), ({"dt": -1.0}, "q_filter.dt"),
     ({"order": 0}, "q_filter.order"), ({"order": 9}, "q_filter.order")],
)  # fmt: skip
def test_the_q_filters_settings_are_validated(kwargs, field) -> None:
    cilc = tl.CILC(L=np.array([[0.0, 1.0]]), lam=0.0)
    with pytest.raises(tl.ValidationError) as err:
        tl.QFilteredLearning(**({"controller": cilc, "cutoff": 2.0, "dt": DT} | kwargs))
    assert err.value.field == field


# ---------------------------------------------------------------------------------------- the lead
def test_the_lead_learns_from_the_error_advanced_by_the_delay() -> None:
    cilc = tl.CILC(L=np.array([[2.0, 1.0]]), lam=0.5)
    rng = np.random.default_rng(1)
    errors, u_b = rng.normal(size=(51, 2)), rng.normal(size=(50, 1))
    memory = cilc.init_memory(50, 2, 1)
    led = tl.LearningLead(cilc, 3).learn(memory, errors, u_b)
    expected = 2.0 * errors[4:, 0] + errors[4:, 1] + 0.5 * u_b[3:, 0]  # L e(k + 1 + d) + lam u_b(k + d)
    np.testing.assert_allclose(led.u_f[:47, 0], expected, rtol=1e-12)
    np.testing.assert_array_equal(tl.LearningLead(cilc, 0).learn(memory, errors, u_b).u_f,
                                  cilc.learn(memory, errors, u_b).u_f)  # fmt: skip


@pytest.mark.parametrize("d", [1, 2, 5])
def test_a_lead_of_d_samples_shifts_the_update_by_exactly_d(d) -> None:
    cilc = tl.CILC(L=np.array([[2.0, 1.0]]), lam=0.5)
    rng = np.random.default_rng(d)
    n = 40
    errors, u_b = rng.normal(size=(n + 1, 2)), rng.normal(size=(n, 1))
    memory = cilc.init_memory(n, 2, 1)
    plain = cilc.learn(memory, errors, u_b).u_f
    led = tl.LearningLead(cilc, d).learn(memory, errors, u_b).u_f
    np.testing.assert_array_equal(led[: n - d], plain[d:])  # the same numbers, d samples earlier
    end = 2.0 * errors[-1, 0] + errors[-1, 1] + 0.5 * u_b[-1, 0]  # the last d repeat the trial's end
    np.testing.assert_allclose(led[n - d :, 0], np.full(d, end), rtol=1e-15)
    assert not np.allclose(led[: n - d], plain[: n - d])  # a shift that is really there


def test_a_batched_lead_is_its_elements() -> None:
    cilc = tl.CILC(L=np.array([[2.0, 1.0]]), lam=0.5)
    rng = np.random.default_rng(3)
    errors, u_b = rng.normal(size=(4, 31, 2)), rng.normal(size=(4, 30, 1))
    lead = tl.LearningLead(cilc, 2)
    batched = lead.learn(lead.init_memory(30, 2, 1, (4,)), errors, u_b).u_f
    for i in range(4):
        np.testing.assert_array_equal(batched[i], lead.learn(lead.init_memory(30, 2, 1), errors[i], u_b[i]).u_f)


def test_the_lead_is_validated() -> None:
    cilc = tl.CILC(L=np.array([[2.0, 1.0]]), lam=0.5)
    for bad in (-1, 1.5, 1001):
        with pytest.raises(tl.ValidationError) as err:
            tl.LearningLead(cilc, bad)
        assert err.value.field == "lead"
