"""The NMPC's real-time iteration compiled to one C call (estimator, preparation, HPIPM).

References: a QP whose solution is known in closed form (the HPIPM code path of
``rovctl.vessel.codegen.compile_with_solver``), and the Python path of the same controller, which
calls the same Functions one by one through CasADi's runtime interface.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from rovctl.control import nmpc
from rovctl.control.nmpc import NMPCConfig, NMPCController
from rovctl.vessel.codegen import compile_with_solver
from rovctl.vessel.integrators import rk4_step


def _qp_function(ubx_y: float) -> ca.Function:
    """min x² + y² + x  s.t.  x + y = 1,  y ≤ ubx_y, as HPIPM's one-stage OCP QP."""
    H = ca.DM([[2.0, 0.0], [0.0, 2.0]])
    A = ca.DM([[1.0, 1.0]])
    qp = ca.conic("q", "hpipm", {"h": H.sparsity(), "a": A.sparsity()},
                  {"N": 0, "nx": [2], "nu": [0], "ng": [1], "error_on_fail": False})
    g = ca.MX.sym("g", 2)
    sol = qp(h=H, g=g, a=A, lba=1.0, uba=1.0, lbx=ca.DM([-10.0, -10.0]), ubx=ca.DM([10.0, ubx_y]))
    return ca.Function("qp_known", [g], [sol["x"], sol["cost"], sol["lam_x"], sol["lam_a"]])


@pytest.mark.parametrize("ubx_y, expected", [(10.0, (0.25, 0.75)), (0.6, (0.4, 0.6))])
def test_compiled_hpipm_solves_a_qp_with_a_known_solution(ubx_y, expected):
    """Stationarity 2x + 1 = λ = 2y with x + y = 1 gives (¼, ¾); with y ≤ 0.6 active, (0.4, 0.6).
    Without the option defaults that ``compile_with_solver`` adds to CasADi's generated HPIPM code the
    first case stopped at HPIPM's iteration limit (its exit tolerances were uninitialised memory).
    Tolerance 1e-6: HPIPM's residual tolerance (res_*_max = 1e-6 by default in CasADi)."""
    f = compile_with_solver(_qp_function(ubx_y), "hpipm")
    x, cost, _, _ = f(np.array([1.0, 0.0]))
    np.testing.assert_allclose(x.ravel(), expected, atol=1e-6)
    assert float(cost.ravel()[0]) == pytest.approx(expected[0] ** 2 + expected[1] ** 2 + expected[0], abs=1e-6)


def _closed_loop(model, cfg, n=25):
    """The controller against the model's RK4 plant with a constant body force (so d̂ moves)."""
    ctrl = NMPCController(model, cfg).prepare()
    plant = rk4_step(model.dynamics_env, cfg.dt, 4)
    theta = np.asarray(model.theta_nominal, float)
    d_true = np.array([40.0, -25.0, 10.0, 0.0, 0.0, 5.0])
    x = np.concatenate([[0.4, -0.3, 0.2, 0.0, 0.0, 0.2], np.zeros(6)])
    eta_d = np.zeros(6)
    z = np.zeros(6)
    ref = type("Ref", (), {"eta_d": eta_d, "eta_dot_d": z, "eta_ddot_d": z, "nu_d": z})
    U, D = [], []
    for k in range(n):
        u = ctrl.step(k * cfg.dt, x, ref)
        assert not ctrl.info["failed"], ctrl.info["status"]
        U.append(u.copy())
        D.append(ctrl.disturbance.copy())
        x = np.array(plant(x, ctrl.T @ u, theta, np.zeros(3), d_true)).ravel()
    return np.array(U), np.array(D), ctrl


def test_compiled_rti_equals_the_python_path(model, monkeypatch):
    """The compiled call composes the Functions the Python path calls one by one, so the commands and
    the disturbance estimates agree to rounding over a closed loop in which d̂ converges to a constant
    40 N force (tolerance 1e-9 relative to the largest command: the same arithmetic, compiled twice).
    N = 5 keeps the generated C small (a few seconds of gcc)."""
    cfg = NMPCConfig(compile=True, rate_limit=None, N=5, qp_solver="hpipm")
    U_c, D_c, ctrl_c = _closed_loop(model, cfg)
    assert ctrl_c._fused is not None and ctrl_c.info["status"] == "hpipm: compiled"
    monkeypatch.setattr(nmpc, "FUSED_QP_SOLVERS", ())
    U_p, D_p, ctrl_p = _closed_loop(model, cfg)
    assert ctrl_p._fused is None
    scale = np.abs(U_p).max()
    np.testing.assert_allclose(U_c, U_p, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(D_c, D_p, rtol=0, atol=1e-9 * np.abs(D_p).max())
    assert abs(D_p[-1, 0]) > 10.0  # the estimator did work in this loop (d̂_X on its way to 40 N)


def test_without_the_solver_s_c_the_controller_warns_and_takes_the_two_call_path(model, monkeypatch, caplog):
    """A machine whose CasADi lacks the solver's headers (or has no compiler) gets one warning and the
    compiled preparation + CasADi's QP interface: the same commands as that path (bit for bit, same
    code), not a traceback."""
    import logging

    from rovctl.vessel import codegen

    def unavailable(*args, **kwargs):
        raise RuntimeError("gcc: hpipm_d_ocp_qp_ipm.h: No such file or directory")

    cfg = NMPCConfig(compile=True, rate_limit=None, N=5, qp_solver="hpipm")
    monkeypatch.setattr(codegen, "compile_with_solver", unavailable)
    with caplog.at_level(logging.WARNING, logger="rovctl.control.nmpc"):
        U_f, _, ctrl_f = _closed_loop(model, cfg, n=5)
    assert ctrl_f._fused is None and ctrl_f._fused_unavailable
    assert sum("one-call compiled RTI is not available" in r.getMessage() for r in caplog.records) == 1
    monkeypatch.setattr(nmpc, "FUSED_QP_SOLVERS", ())
    U_p, _, _ = _closed_loop(model, cfg, n=5)
    np.testing.assert_array_equal(U_f, U_p)
