"""The supervisor's step Function (:func:`rovctl.mission.supervisor.supervisor_step_function`).

References: the timeouts, the resume time and the abort timeout counted in samples (a condition held
for exactly its timeout triggers at that sample, not one later); the climb in closed form, the
first-order step response z(t) = z* + (z₀ − z*) e^(−t/τ) (thesis (4.7)) sampled exactly; the
altitude floor's hysteresis rule written out; and the numpy supervisor this Function replaced, kept
here as a second implementation, driven by the same random fault sequences.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from rovctl.guidance import hold_reference
from rovctl.guidance.reference import REFERENCE_SIZE, reference_vector
from rovctl.mission.supervisor import (CONDITIONS, MODES, SUPERVISOR_STATE, Supervisor,
                                       SupervisorConfig, initial_state, supervisor_step_function)

DT = 0.1


def _pose(z=20.0):
    ref = hold_reference(3.0, -4.0, z, 0.7, waypoint=2)
    x = np.r_[3.0, -4.0, z, 0.0, 0.0, 0.7, np.zeros(6)]
    return ref, x


def _kinds(sup):
    return [(e["event"], e["condition"], round(e["t"], 9)) for e in sup.events]


def test_the_function_is_named_sx_and_generates_c(tmp_path):
    f = supervisor_step_function(SupervisorConfig(), 5.0, DT)
    assert f.is_a("SXFunction")
    assert f.name_in() == ["x", "t", "ref", "x_ctrl", "status", "monitored", "seabed_depth", "seabed_valid",
                           "altitude_est", "floor_from_sonar", "actuation_lost"]
    assert f.name_out() == ["x_next", "ref_out", "mode", "resume", "events", "finished"]
    assert f.size1_in(0) == f.size1_out(0) == len(SUPERVISOR_STATE) and f.size1_in(2) == REFERENCE_SIZE
    gen = ca.CodeGenerator("supervisor_step.c")  # no callback, no plugin: C exists
    gen.add(f)
    gen.generate(f"{tmp_path}/")
    assert "supervisor_step" in (tmp_path / "supervisor_step.c").read_text()
    # all clear in mission mode: the guidance's reference passes through untouched
    ref, x = _pose()
    out = f(initial_state(), 0.0, reference_vector(ref), x, np.zeros(5), np.ones(5), 0.0, 0.0, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(np.asarray(out[1]).ravel(), reference_vector(ref))
    assert float(out[2]) == MODES["mission"] and not np.asarray(out[4]).any()


@pytest.mark.parametrize("condition,key", [("altitude_lost", "altitude_timeout"), ("observer", "observer_timeout"),
                                           ("solver", "solver_timeout")])
@pytest.mark.parametrize("timeout", [0.0, 0.3, 1.0, 2.5])
def test_a_condition_held_for_exactly_its_timeout_triggers_at_that_sample(condition, key, timeout):
    """Bad from sample k0 on: the timer reads 0 at k0, so the trigger is at k0 + timeout/dt exactly
    (the 1e-9 s tolerance absorbs the rounding of a sum of dt); a break one sample earlier resets it."""
    cfg = SupervisorConfig(**{key: timeout})
    ref, x = _pose()
    k0, n = 7, round(timeout / DT)
    sup = Supervisor(cfg, 5.0, DT)
    for k in range(k0 + n + 5):
        sup.step(k * DT, DT, ref if sup.mode == MODES["mission"] else None, x, {condition: k >= k0})
    assert _kinds(sup)[0] == ("safe", condition, round((k0 + n) * DT, 9))
    if n == 0:  # a zero timeout triggers at the first bad sample: no break to test
        return
    # the same fault with one clear sample just before the timeout: no trigger until it has held again
    k_break = k0 + n - 1
    sup = Supervisor(cfg, 5.0, DT)
    for k in range(k0 + 2 * n + 5):
        sup.step(k * DT, DT, ref if sup.mode == MODES["mission"] else None, x, {condition: k >= k0 and k != k_break})
    assert _kinds(sup)[0] == ("safe", condition, round((k_break + 1 + n) * DT, 9))


@pytest.mark.parametrize("seabed", [None, 30.0, 22.0])
def test_the_climb_is_the_exact_first_order_step_response(seabed):
    """z_d(k dt) = z* + (z₀ − z*) e^(−k dt/τ), ż_d = (z* − z_d)/τ, z̈_d = −ż_d/τ (thesis (4.7)).
    1e-12 m: the recursion's rounding, n·ε·|z₀ − z*| ≈ 300 · 2.2e-16 · 5 m ≈ 3e-13 m."""
    cfg = SupervisorConfig(abort_timeout=1e3)
    z0 = 20.0
    ref, x = _pose(z0)
    z_star = z0 - cfg.climb_without_seabed if seabed is None else min(z0, seabed - cfg.safe_altitude)
    sup = Supervisor(cfg, 5.0, DT)
    if seabed is not None:
        sup.seabed_seen(seabed)
    sup.step(0.0, DT, ref, x, {"altitude_lost": False})
    sup.fail_actuation(DT, "both verticals failed")
    tau = cfg.climb_time_constant
    for k in range(300):
        r = sup.step((k + 1) * DT, DT, ref if sup.mode == MODES["mission"] else None, x, {})
        z_exact = z_star + (z0 - z_star) * math.exp(-k * DT / tau)
        assert r.eta_d[2] == pytest.approx(z_exact, abs=1e-12)
        assert r.eta_dot_d[2] == pytest.approx((z_star - z_exact) / tau, abs=1e-12)
        assert r.eta_ddot_d[2] == pytest.approx(-(z_star - z_exact) / tau ** 2, abs=1e-12)
        assert r.nu_d[2] == r.eta_dot_d[2]  # ψ-rotation leaves heave alone (thesis (4.8))
        # hold: the guidance's horizontal pose, heading and line
        assert (r.eta_d[0], r.eta_d[1], r.eta_d[5], r.waypoint) == (3.0, -4.0, 0.7, 2)
        assert not r.on_line and math.isnan(r.cross_track)
    assert sup.state[SUPERVISOR_STATE.index("z_target")] == z_star


def test_the_climb_never_goes_above_min_depth():
    cfg = SupervisorConfig(min_depth=0.5)
    ref, x = _pose(3.0)  # 3 m deep: climbing 5 m would surface
    sup = Supervisor(cfg, 5.0, DT)
    sup.fail_actuation(0.0, "x")
    sup.step(0.0, DT, ref, x, {})
    assert sup.state[SUPERVISOR_STATE.index("z_target")] == 0.5


def test_resume_exactly_resume_time_after_the_first_clear_sample():
    """Lost from 1.0 s (sample 10) to 4.0 s: safe at 3.0 s (altitude_timeout 2 s), clear from sample
    40, so resume at 40·dt + resume_time = 6.0 s, where step returns None and the mode is mission."""
    cfg = SupervisorConfig()
    ref, x = _pose()
    sup = Supervisor(cfg, 5.0, DT)
    nones = []
    for k in range(80):
        t = k * DT
        r = sup.step(t, DT, ref if sup.mode == MODES["mission"] else None, x, {"altitude_lost": 10 <= k < 40})
        if r is None:
            nones.append(k)
            assert sup.mode == MODES["mission"]
    assert nones == [40 + round(cfg.resume_time / DT)]
    assert _kinds(sup) == [("safe", "altitude_lost", 3.0), ("resume", "altitude_lost", 6.0)]
    assert sup.events[1]["reason"] == "every condition clear for 2.0 s"


def test_abort_abort_timeout_after_the_safe_state_began_and_finished_settle_time_later():
    cfg = SupervisorConfig()  # abort 60 s
    ref, x = _pose()
    sup = Supervisor(cfg, settle_time=5.0, dt=DT)
    sup.fail_actuation(2.0, "both verticals failed")
    done = []
    for k in range(20, 20 + 700):
        t = k * DT
        r = sup.step(t, DT, ref if sup.mode == MODES["mission"] else None, x, {})
        done.append((t, sup.mode, r.done, sup.finished))
        if sup.finished:
            break
    assert _kinds(sup) == [("fault", "actuation", 2.0), ("safe", "actuation", 2.0), ("abort", "actuation", 62.0)]
    assert sup.abort_reason == ("actuation: both verticals failed; not cleared within the 60 s abort timeout")
    assert sup.aborted_at == pytest.approx(62.0, abs=1e-12)
    t_end, mode, is_done, _ = done[-1]
    assert t_end == pytest.approx(62.0 + 5.0, abs=1e-9) and mode == MODES["aborted"] and is_done
    assert all(m != MODES["aborted"] or d for _, m, d, _ in done)  # done once aborted


def test_the_floor_latch_and_its_hysteresis():
    """Below min_altitude: bad at once; clear only above min_altitude + floor_hysteresis; held while
    the estimate is invalid (the loop's rule)."""
    cfg = SupervisorConfig(min_altitude=1.0, floor_hysteresis=0.5, resume_time=0.0, abort_timeout=1e3)
    ref, x = _pose()
    sup = Supervisor(cfg, 5.0, DT)
    alts = [3.0, 0.9, 1.2, None, 1.4, 1.6, 1.2]
    latch = []
    for k, a in enumerate(alts):
        if a is not None:
            sup.seabed_seen(x[2] + a, a)
        sup.step(k * DT, DT, ref if sup.mode == MODES["mission"] else None, x, {"altitude_lost": a is None})
        latch.append(sup.state[SUPERVISOR_STATE.index("floor_fault")])
    assert latch == [0, 1, 1, 1, 1, 0, 0]
    assert [e["event"] for e in sup.events] == ["safe", "resume"] and sup.events[1]["t"] == pytest.approx(5 * DT)


def test_disabled_supervisor_logs_each_episode_once_and_flies_on():
    """Bad from 0.5 s to 1.1 s and from 2.0 s: with a 0.2 s timeout each episode triggers at its
    third sample (0.7 s, 2.2 s) and is logged there once; the reference passes through."""
    cfg = SupervisorConfig(enabled=False, solver_timeout=0.2)
    ref, x = _pose()
    sup = Supervisor(cfg, 5.0, DT)
    for k in range(30):
        r = sup.step(k * DT, DT, ref, x, {"solver": 5 <= k < 12 or k >= 20})
        assert r is ref and sup.mode == MODES["mission"]
    assert _kinds(sup) == [("fault", "solver", 0.7), ("fault", "solver", 2.2)]
    assert sup.events[0]["reason"] == "supervisor disabled: mission continues"


# ------------------------------------------------------------------------------------------------
# the numpy supervisor this Function replaced, kept as the second implementation


class _NumpySupervisor:
    def __init__(self, cfg, settle_time):
        self.cfg, self.settle_time = cfg, settle_time
        self.timeouts = {"altitude_lost": cfg.altitude_timeout, "altitude_floor": 0.0,
                         "observer": cfg.observer_timeout, "solver": cfg.solver_timeout, "actuation": 0.0}
        self._bad_for = {c: -1.0 for c in CONDITIONS}
        self._clear_for = -1.0
        self.mode = 0
        self.events = []
        self.abort_reason = self.aborted_at = self._cause = self._hold = None
        self._safe_since, self._z, self._z_target, self._seabed = 0.0, 0.0, math.nan, math.nan
        self._permanent, self._last_t = {}, 0.0

    def seabed_seen(self, depth):
        if math.isfinite(depth):
            self._seabed = float(depth)

    def fail_actuation(self, t, why):
        self._permanent["actuation"] = why
        self._log(t, "fault", "actuation", why)

    def step(self, t, dt, ref, x_ctrl, status):
        self._last_t = t
        present = [c for c in CONDITIONS if c in self._permanent or status.get(c, False)]
        for c in CONDITIONS:
            b = self._bad_for[c]
            self._bad_for[c] = (0.0 if b < 0 else b + dt) if c in present else -1.0
        triggered = [c for c in present if self._bad_for[c] >= self.timeouts[c] - 1e-9]
        if not self.cfg.enabled:
            for c in triggered:
                if self._bad_for[c] - dt < self.timeouts[c] - 1e-9:  # (was `< dt`: silent for timeouts ≥ dt)
                    self._log(t, "fault", c, "supervisor disabled: mission continues")
            return ref
        if self.mode == 0:
            if not triggered:
                return ref
            self._enter_safe(t, ref, x_ctrl, triggered[0])
        elif self.mode == 1:
            self._clear_for = -1.0 if present else (0.0 if self._clear_for < 0 else self._clear_for + dt)
            if t - self._safe_since >= self.cfg.abort_timeout - 1e-9:
                self.mode, self.aborted_at = 2, t
                self.abort_reason = self._reason(self._cause)
                self._log(t, "abort", self._cause, self.abort_reason)
            elif self._clear_for >= self.cfg.resume_time - 1e-9:
                self.mode = 0
                self._log(t, "resume", self._cause, f"every condition clear for {self._clear_for:.1f} s")
                return None
        x, y, psi, wp = self._hold
        if math.isfinite(self._seabed):
            self._z_target = max(min(self._z_target, self._seabed - self.cfg.safe_altitude), self.cfg.min_depth)
        T = self.cfg.climb_time_constant
        rate = (self._z_target - self._z) / T  # thesis (4.7), exact ZOH
        z, a = self._z, math.exp(-dt / T)
        self._z = a * self._z + (1.0 - a) * self._z_target
        return hold_reference(x, y, z, psi, rate, -rate / T, wp, done=self.mode == 2)

    @property
    def finished(self):
        return self.aborted_at is not None and self._last_t - self.aborted_at >= self.settle_time

    def _reason(self, cause):
        texts = {"altitude_lost": f"no valid altitude for more than {self.cfg.altitude_timeout:g} s",
                 "altitude_floor": f"estimated altitude below the {self.cfg.min_altitude:g} m floor",
                 "observer": f"observer gated its measurements for more than {self.cfg.observer_timeout:g} s",
                 "solver": f"NMPC solves failed for more than {self.cfg.solver_timeout:g} s",
                 "actuation": self._permanent.get("actuation", "a thruster failure the allocation cannot absorb")}
        if self.mode == 2:
            return f"{cause}: {texts[cause]}; not cleared within the {self.cfg.abort_timeout:g} s abort timeout"
        return f"{cause}: {texts[cause]}"

    def _enter_safe(self, t, ref, x_ctrl, cause):
        self.mode, self._cause, self._safe_since, self._clear_for = 1, cause, t, -1.0
        x, y, z, psi, wp = (ref.eta_d[0], ref.eta_d[1], ref.eta_d[2], ref.eta_d[5], ref.waypoint)
        self._hold = (x, y, psi, wp)
        z_now = min(z, float(x_ctrl[2]))
        target = (min(z_now, self._seabed - self.cfg.safe_altitude) if math.isfinite(self._seabed)
                  else z_now - self.cfg.climb_without_seabed)
        self._z_target = max(target, self.cfg.min_depth)
        self._z = z
        self._log(t, "safe", cause, self._reason(cause) + f"; holding, climbing to z = {self._z_target:.2f} m")

    def _log(self, t, event, condition, reason):
        self.events.append({"t": float(t), "event": event, "condition": condition or "", "mode": int(self.mode),
                            "reason": reason})


@pytest.mark.parametrize("seed", range(6))
def test_agrees_with_the_numpy_supervisor_on_random_fault_sequences(seed):
    """Bursts of every condition, seabed estimates rising and falling, a permanent fault late: the
    same events (text, time, mode), the same references to the last bit, the same mode each sample.
    Bit-equality: both evaluate the same IEEE operations in the same order."""
    rng = np.random.default_rng(seed)
    cfg = SupervisorConfig(altitude_timeout=0.4, observer_timeout=0.8, solver_timeout=0.3, resume_time=0.5,
                           abort_timeout=6.0, enabled=bool(seed != 5))
    dt = 0.05
    a, b = Supervisor(cfg, 1.0, dt), _NumpySupervisor(cfg, 1.0)
    n = 1500
    # two-state Markov bursts per condition: stays bad ~10 samples, clear ~60
    bad = {c: False for c in ("altitude_lost", "altitude_floor", "observer", "solver")}
    t_fail = rng.uniform(0.6, 1.0) * n * dt if seed % 2 else math.inf
    for k in range(n):
        t = k * dt
        for c in bad:
            bad[c] = rng.random() < (0.9 if bad[c] else 0.015)
        if abs(t - t_fail) < dt / 2:
            a.fail_actuation(t, "lateral lost")
            b.fail_actuation(t, "lateral lost")
        if rng.random() < 0.3:
            d = 30.0 + 3.0 * math.sin(0.01 * k) + rng.normal(0, 0.1)
            a.seabed_seen(d)
            b.seabed_seen(d)
        z = 24.0 + 2.0 * math.sin(0.003 * k)
        ref = hold_reference(rng.normal(), rng.normal(), z, rng.uniform(-3, 3), 0.01, 0.0, waypoint=k // 200)
        x = np.r_[rng.normal(size=2), z + rng.normal(0, 0.3), 0, 0, rng.uniform(-3, 3), rng.normal(size=6)]
        status = {"solver": bad["solver"]}
        if seed % 3:  # a scenario with a sonar and an observer
            status.update(altitude_lost=bad["altitude_lost"], altitude_floor=bad["altitude_floor"],
                          observer=bad["observer"])
        ra = a.step(t, dt, ref if a.mode == 0 else None, x, status)
        rb = b.step(t, dt, ref if b.mode == 0 else None, x, status)
        assert a.mode == b.mode and a.finished == b.finished, k
        if rb is None or ra is None:
            assert ra is rb is None, k
        else:
            np.testing.assert_array_equal(reference_vector(ra), reference_vector(rb), err_msg=str(k))
        if a.finished:
            break
    assert a.events == b.events and a.abort_reason == b.abort_reason
    assert len(a.events) >= 2 or not cfg.enabled


def test_the_compiled_function_agrees_with_the_vm():
    """The same Function compiled to C (cached) against the CasADi VM on one fault sequence: the same
    events and references to 1e-12 m (the C compiler may reorder nothing here; the margin is for an
    FMA contraction of the climb's a·z + (1 − a)·z*)."""
    cfg = SupervisorConfig(altitude_timeout=0.4, resume_time=0.5, abort_timeout=4.0)
    vm, cc = Supervisor(cfg, 1.0, DT), Supervisor(cfg, 1.0, DT, native=True)
    ref, x = _pose()
    for k in range(120):
        lost = 10 <= k < 20 or k >= 40
        if k % 3 == 0:
            vm.seabed_seen(30.0 + 0.01 * k, 10.0)
            cc.seabed_seen(30.0 + 0.01 * k, 10.0)
        ra = vm.step(k * DT, DT, ref if vm.mode == 0 else None, x, {"altitude_lost": lost})
        rb = cc.step(k * DT, DT, ref if cc.mode == 0 else None, x, {"altitude_lost": lost})
        assert (ra is None) == (rb is None)
        if ra is not None:
            np.testing.assert_allclose(reference_vector(rb), reference_vector(ra), rtol=0, atol=1e-12)
    np.testing.assert_allclose(cc.state, vm.state, rtol=0, atol=1e-12)
    assert cc.events == vm.events and [e["event"] for e in vm.events] == ["safe", "resume", "safe", "abort"]
