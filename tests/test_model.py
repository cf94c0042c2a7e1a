"""The symbolic model against independent references: kinematics, restoring forces, the
regressor, the linearity check, the dynamics, and the extended form's physics."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from conftest import restoring_vector, rot_zyx
from rovctl import ModelError, ModelOptions, VesselModel
from rovctl.vessel.model import coriolis_from_mass, skew

angle = st.floats(-np.pi, np.pi, allow_nan=False)
pitch = st.floats(-1.4, 1.4, allow_nan=False)  # away from the zyx singularity at ±π/2
rate = st.floats(-1.0, 1.0, allow_nan=False)


def _np(f, *args):
    return np.array(f(*args), dtype=float)


# --------------------------------------------------------------------------------------------
# kinematics


@settings(max_examples=200, deadline=None)
@given(angle, angle, angle)
def test_rotation_orthonormal_det_one(model, phi, th, psi):
    R = _np(model.R, [phi, th, psi])
    # a product of three rotations: orthonormal to float rounding (a few ulps per entry)
    np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


@settings(max_examples=100, deadline=None)
@given(angle, pitch, angle)
def test_rotation_matches_scipy(model, phi, th, psi):
    # reference: scipy's intrinsic z-y'-x'' rotation (Fossen's zyx convention), and the product of
    # elementary rotations; both to float rounding
    R = _np(model.R, [phi, th, psi])
    np.testing.assert_allclose(R, Rotation.from_euler("ZYX", [psi, th, phi]).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(R, rot_zyx(phi, th, psi), atol=1e-14)


def _gauss_legendre_integral(f, a, b, n=8):
    x, w = np.polynomial.legendre.leggauss(n)
    s = 0.5 * (b - a) * x + 0.5 * (a + b)
    return 0.5 * (b - a) * sum(wi * f(si) for wi, si in zip(w, s))


@settings(max_examples=60, deadline=None)
@given(angle, st.floats(-1.2, 1.2), angle, rate, rate, rate, rate, rate, rate)
def test_J_against_finite_differences(model, phi, th, psi, u, v, w, p, q, r):
    """η̇ = J(Θ)ν against a central difference of η along the exact motion with constant ν.

    With constant body velocities the attitude is R(s) = R0 expm(S(ω) s) exactly, and the position
    p(s) = p0 + ∫ R(σ) v dσ (8-point Gauss–Legendre, exact to ~1e-20 over the tiny interval). The
    Euler angles of R(±h) come from scipy, so the reference never uses J or T.
    """
    v_b, omega = np.array([u, v, w]), np.array([p, q, r])
    R0 = Rotation.from_euler("ZYX", [psi, th, phi]).as_matrix()
    S = np.array(ca.DM(skew(ca.DM(omega))))
    h = 1e-5

    def euler(s):
        psi_s, th_s, phi_s = Rotation.from_matrix(R0 @ expm(S * s)).as_euler("ZYX")
        return np.array([phi_s, th_s, psi_s])

    def pos(s):
        return _gauss_legendre_integral(lambda sig: R0 @ expm(S * sig) @ v_b, 0.0, s)

    d_euler = euler(h) - euler(-h)
    d_euler = np.arctan2(np.sin(d_euler), np.cos(d_euler))  # ψ, φ may wrap at ±π
    eta_dot_fd = np.concatenate([(pos(h) - pos(-h)) / (2 * h), d_euler / (2 * h)])
    eta_dot = _np(model.J, [phi, th, psi]) @ np.concatenate([v_b, omega])
    # central difference: truncation ~h²·|η⃛| ≲ 1e-10·(1/cos²θ)³, rounding ~1e-16/h = 1e-11;
    # 1e-7 leaves a margin for cos θ down to cos 1.2 ≈ 0.36
    np.testing.assert_allclose(eta_dot, eta_dot_fd, rtol=0, atol=1e-7)


@settings(max_examples=50, deadline=None)
@given(angle, pitch, angle)
def test_J_inverse(model, phi, th, psi):
    # J⁻¹ J = I; conditioning of T grows like 1/cos θ, so allow 1e-12 instead of ulps
    Th = [phi, th, psi]
    np.testing.assert_allclose(_np(model.J_inverse, Th) @ _np(model.J, Th), np.eye(6), atol=1e-12)


# --------------------------------------------------------------------------------------------
# restoring forces


@pytest.mark.parametrize("phi, th", [(np.pi / 6, np.pi / 4), (-np.pi / 3, np.pi / 6), (0.0, 0.0)])
def test_restoring_hand_worked(params, model, phi, th):
    # reference: thesis §2.2.3 evaluated by hand with W = 405 N, B = 400 N, r_g = (0, 0, 0.3),
    # r_b = 0, so W − B = 5 N, z_gW − z_bB = 121.5 N·m and the x, y terms vanish
    W, B, zg = params.W, params.B, params.r_g[2]
    WB, zW = W - B, zg * W
    assert (WB, zW) == (5.0, 121.5)
    expected = np.array([
        WB * np.sin(th),
        -WB * np.cos(th) * np.sin(phi),
        -WB * np.cos(th) * np.cos(phi),
        zW * np.cos(th) * np.sin(phi),
        zW * np.sin(th),
        0.0,
    ])
    g = _np(model.restoring, [1.0, 2.0, 3.0, phi, th, 0.4]).ravel()
    np.testing.assert_allclose(g, expected, rtol=1e-14, atol=1e-13)  # float rounding only
    if (phi, th) == (np.pi / 6, np.pi / 4):
        # the same numbers written out: sin45 = cos45 = √2/2, sin30 = 1/2, cos30 = √3/2
        r2 = np.sqrt(2) / 2
        np.testing.assert_allclose(g, [5 * r2, -2.5 * r2, -5 * r2 * np.sqrt(3) / 2, 60.75 * r2, 121.5 * r2, 0],
                                   rtol=1e-14, atol=1e-13)


@settings(max_examples=50, deadline=None)
@given(angle, pitch, st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.1, 0.1))
def test_restoring_against_force_vectors(params, phi, th, xg, yg, xb):
    # reference: Fossen (2011) eq. 4.5, g = −[Rᵀ(f_g + f_b); r_g × Rᵀf_g + r_b × Rᵀf_b], built from
    # the weight and buoyancy vectors (conftest.restoring_vector), with every lever arm non-zero so
    # all terms of the printed formula are exercised
    p = params.replace(r_g=[xg, yg, 0.3], r_b=[xb, -0.05, 0.1])
    m = VesselModel(p)
    g = _np(m.restoring, [0, 0, 0, phi, th, 0.0]).ravel()
    np.testing.assert_allclose(g, restoring_vector(p, phi, th), rtol=0, atol=1e-11)  # ~ulps of 400 N


# --------------------------------------------------------------------------------------------
# inverse dynamics, regressor, linearity


def _random_points(rng, n):
    for _ in range(n):
        eta = np.concatenate([rng.uniform(-50, 50, 3), rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 1)])
        yield eta, rng.uniform(-1.5, 1.5, 6), rng.uniform(-2, 2, 6)


def test_inverse_dynamics_against_numpy(model, thesis_numpy):
    # reference: thesis (2.2) written independently in numpy (conftest.ThesisNumpy)
    rng = np.random.default_rng(11)
    for eta, nu, a in _random_points(rng, 50):
        tau = _np(model.inverse_dynamics, eta, nu, a).ravel()
        ref = thesis_numpy.inverse(eta, nu, a)
        np.testing.assert_allclose(tau, ref, rtol=1e-12, atol=1e-10)  # rounding of ~1e3 N sums


def test_regressor_times_theta_is_tau(model):
    # Φθ = τ for the nominal θ and for random θ (τ is linear in θ); rel 1e-9 is the issue's
    # acceptance figure, the observed error is at rounding level (~1e-15)
    rng = np.random.default_rng(12)
    for k, (eta, nu, a) in enumerate(_random_points(rng, 100)):
        theta = model.theta_nominal if k % 2 == 0 else rng.uniform(-500, 500, model.n_theta)
        Phi = _np(model.regressor, eta, nu, a)
        assert Phi.shape == (6, model.n_theta)
        tau = _np(model.inverse_dynamics_theta, eta, nu, a, theta).ravel()
        np.testing.assert_allclose(Phi @ theta, tau, rtol=1e-9, atol=1e-9 * np.abs(tau).max())


def test_regressor_against_finite_differences(model):
    # Φ[:, k] = ∂τ/∂θ_k by central differences of inverse_dynamics_theta; τ is linear in θ, so the
    # difference is exact up to rounding: ~1e-16·|τ|/δ with |τ| ~ 1e4, δ = 1e-2 → 1e-10
    rng = np.random.default_rng(13)
    delta = 1e-2
    for eta, nu, a in _random_points(rng, 5):
        theta = rng.uniform(-300, 300, model.n_theta)
        Phi = _np(model.regressor, eta, nu, a)
        for k in range(model.n_theta):
            e = np.zeros(model.n_theta)
            e[k] = delta
            fd = (_np(model.inverse_dynamics_theta, eta, nu, a, theta + e)
                  - _np(model.inverse_dynamics_theta, eta, nu, a, theta - e)).ravel() / (2 * delta)
            np.testing.assert_allclose(Phi[:, k], fd, rtol=0, atol=1e-8, err_msg=model.theta_names[k])


def test_theta_nominal_from_parameters(model, params):
    th = model.theta_dict()
    # reference: the file's numbers (M entries, W − B, z_gW − z_bB)
    assert th["M_15"] == 121.5 and th["M_24"] == -121.5 and th["M_44"] == 98.21
    assert th["W_minus_B"] == 5.0 and th["zgW_minus_zbB"] == pytest.approx(121.5, rel=1e-15)
    assert th["K_cd_1"] == -10.0 and th["w_2"] == -50.0 and th["D_q_3"] == 578.2
    assert len(set(model.theta_names)) == model.n_theta == 49


class _SquaredDamping(VesselModel):
    """A model made nonlinear in θ: surge linear damping θ_{D_l_1}² u instead of θ_{D_l_1} u."""

    def inverse_dynamics_expr(self, eta, nu, nu_dot, theta, current=None, tau_ext=None):
        tau = super().inverse_dynamics_expr(eta, nu, nu_dot, theta, current, tau_ext)
        k = self.theta_index("D_l_1")
        return tau + ca.vertcat(theta[k] ** 2 * nu[0] - theta[k] * nu[0], ca.DM.zeros(5, 1))


def test_linearity_check_raises(params):
    with pytest.raises(ModelError, match="D_l_1"):
        _SquaredDamping(params).regressor


def test_linearity_check_passes_for_both_forms(model, extended_model):
    # no ModelError: both forms are linear in θ
    assert model.regressor.size_out(0) == extended_model.regressor.size_out(0) == (6, 49)


# --------------------------------------------------------------------------------------------
# dynamics


def test_dynamics_against_numpy(model, thesis_numpy):
    # reference: the numpy thesis model; ν̇ = M⁻¹(...) with cond(M) ≈ 10, so a few 1e-15 relative
    rng = np.random.default_rng(14)
    for eta, nu, _ in _random_points(rng, 50):
        x = np.concatenate([eta, nu])
        tau = rng.uniform(-500, 500, 6)
        np.testing.assert_allclose(_np(model.dynamics, x, tau).ravel(), thesis_numpy.rhs(x, tau),
                                   rtol=1e-11, atol=1e-11)


def test_dynamics_inverts_inverse_dynamics(model):
    # the kinetics solved for ν̇ and put back into the inverse dynamics give τ again
    rng = np.random.default_rng(15)
    for eta, nu, _ in _random_points(rng, 20):
        tau = rng.uniform(-500, 500, 6)
        nu_dot = _np(model.dynamics, np.concatenate([eta, nu]), tau).ravel()[6:]
        np.testing.assert_allclose(_np(model.inverse_dynamics, eta, nu, nu_dot).ravel(), tau, atol=1e-9)


def test_equilibrium_force_holds_still(model):
    # τ = K_cd(η − η_cd) + g(η) − w at ν = 0 gives ẋ = 0 (the definition of an equilibrium)
    eta = np.array([3.0, -2.0, 10.0, 0.1, -0.2, 1.0])
    tau = model.equilibrium_force(eta)
    np.testing.assert_allclose(_np(model.dynamics, np.concatenate([eta, np.zeros(6)]), tau).ravel(), 0, atol=1e-13)


def test_linearize_against_finite_differences(model):
    x0 = np.array([1.0, 2.0, 3.0, 0.1, -0.1, 0.5, 0.3, -0.2, 0.1, 0.05, -0.05, 0.1])
    tau0 = np.array([50.0, -20, 10, 1, -2, 3])
    A, B = model.linearize(x0, tau0)
    f = lambda x, t: _np(model.dynamics, x, t).ravel()
    d = 1e-6
    A_fd = np.column_stack([(f(x0 + d * e, tau0) - f(x0 - d * e, tau0)) / (2 * d) for e in np.eye(12)])
    B_fd = np.column_stack([(f(x0, tau0 + d * e) - f(x0, tau0 - d * e)) / (2 * d) for e in np.eye(6)])
    # central differences with d = 1e-6: truncation ~d²·f‴ and rounding ~1e-16/d, both < 1e-8
    np.testing.assert_allclose(A, A_fd, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, atol=1e-9)


# --------------------------------------------------------------------------------------------
# the extended form


def _env(model, x, tau, current=(0, 0, 0), tau_ext=np.zeros(6)):
    return _np(model.dynamics_env, x, tau, model.theta_nominal, list(current), tau_ext).ravel()


def test_extended_without_current_at_rest_has_no_coriolis(params, extended_model):
    # at ν = 0 and no current, C(ν)ν = 0: the extended model equals the same model without the
    # Coriolis terms (float rounding only)
    no_cor = VesselModel(params, ModelOptions(coriolis=False, relative_current=True, rotated_mooring=True))
    rng = np.random.default_rng(16)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-20, 20, 3), rng.uniform(-0.5, 0.5, 3), np.zeros(6)])
        tau = rng.uniform(-300, 300, 6)
        np.testing.assert_allclose(_env(extended_model, x, tau), _env(no_cor, x, tau), rtol=0, atol=1e-14)


def test_coriolis_matrix_is_skew_symmetric(params):
    # C(ν) = −C(ν)ᵀ (Fossen 2011 Thm 3.2), hence νᵀC(ν)ν = 0: Coriolis forces do no work
    nu = ca.SX.sym("nu", 6)
    C = ca.Function("C", [nu], [coriolis_from_mass(ca.DM(params.M), nu)])
    rng = np.random.default_rng(17)
    for _ in range(20):
        n = rng.uniform(-2, 2, 6)
        Cn = _np(C, n)
        np.testing.assert_allclose(Cn + Cn.T, 0, atol=1e-12)
        assert abs(n @ Cn @ n) < 1e-10 * np.abs(Cn).max()


def _coriolis_force(params, extended_model, nu):
    """C(ν)ν of the extended model: its inverse dynamics with minus without the Coriolis terms."""
    no_cor = VesselModel(params, ModelOptions(coriolis=False, relative_current=True, rotated_mooring=True))
    eta = np.array([1.0, 2.0, 3.0, 0.2, -0.1, 0.4])
    a = np.zeros(6)
    return (_np(extended_model.inverse_dynamics, eta, nu, a) - _np(no_cor.inverse_dynamics, eta, nu, a)).ravel()


def test_coriolis_force_does_no_work_and_matches_newton_euler(params, extended_model):
    """The model's Coriolis force against the rigid-body Newton–Euler equations (Fossen 2011 eq.
    3.19/3.20): m[ω×v + ω×(ω×r_g)] and ω×(I_o ω) + m r_g×(ω×v), with m, r_g and I_o from the file
    (M_A = 0 in minerva.toml, so M = M_RB)."""
    m, r_g, I_o = params.M[0, 0], params.r_g, params.M[3:, 3:]
    # M's coupling block is −m S(r_g) (Fossen eq. 3.44), consistent with r_g of [restoring]
    np.testing.assert_allclose(params.M[:3, 3:], -m * np.array(ca.DM(skew(ca.DM(r_g)))), atol=1e-12)
    rng = np.random.default_rng(18)
    for _ in range(20):
        nu = rng.uniform(-1, 1, 6)
        v, w = nu[:3], nu[3:]
        c = _coriolis_force(params, extended_model, nu)
        ref = np.concatenate([m * (np.cross(w, v) + np.cross(w, np.cross(w, r_g))),
                              np.cross(w, I_o @ w) + m * np.cross(r_g, np.cross(w, v))])
        np.testing.assert_allclose(c, ref, atol=1e-11)  # rounding of ~1e2 N terms
        assert abs(nu @ c) < 1e-11  # power of the Coriolis force is zero


@pytest.mark.parametrize("psi", [0.0, 0.9])
def test_relative_current_damping_at_rest(params, extended_model, psi):
    """A vehicle at rest in a current feels the damping of ν_r = −ν_c: M Δν̇ = D_l ν_c + D_q|ν_c|ν_c,
    with ν_c = Rᵀ v_c the current in the body frame (Fossen 2011 §10.3)."""
    v_c = np.array([0.3, -0.2, 0.05])
    x = np.concatenate([[5, -3, 20, 0.1, -0.05, psi], np.zeros(6)])
    tau = np.array([10.0, 20, -30, 1, 2, 3])
    d_nu_dot = (_env(extended_model, x, tau, v_c) - _env(extended_model, x, tau))[6:]
    nu_c = np.concatenate([rot_zyx(0.1, -0.05, psi).T @ v_c, np.zeros(3)])
    expected = params.D_l * nu_c + params.D_q * np.abs(nu_c) * nu_c
    # at ν = 0: ω = 0, so ν̇_c = 0 and C(ν) = 0, and M_A = 0 leaves C_A = 0; only the damping changes
    np.testing.assert_allclose(params.M @ d_nu_dot, expected, rtol=1e-10, atol=1e-12)
    assert expected[0] * nu_c[0] > 0  # the force pushes the vehicle along with the current


def test_rotated_mooring(params):
    # the extended form's mooring force is Rᵀ K (p − p_cd): at ν = 0, no current, it is the only
    # term that differs from the thesis form's K (η − η_cd)
    rot = VesselModel(params, ModelOptions(rotated_mooring=True))
    eta = np.array([4.0, -6.0, 12.0, 0.0, 0.0, 1.1])
    a = np.zeros(6)
    diff = (_np(rot.inverse_dynamics, eta, np.zeros(6), a) - _np(VesselModel(params).inverse_dynamics, eta,
                                                                   np.zeros(6), a)).ravel()
    K = params.K_cd[:3] * eta[:3]
    expected = np.concatenate([rot_zyx(0, 0, 1.1).T @ K - K, np.zeros(3)])
    np.testing.assert_allclose(diff, expected, atol=1e-12)


def test_wrap_angle_is_one_rule_for_numbers_arrays_and_expressions():
    from rovctl.vessel.model import wrap_angle

    rng = np.random.default_rng(3)
    a = rng.uniform(-3.0, 3.0, 200)
    k = rng.integers(-5, 6, 200)
    w = wrap_angle(a + 2.0 * np.pi * k)
    # wrapping removes whole turns only: equal to the unwrapped angle to rounding of the turns added
    np.testing.assert_allclose(w, a, rtol=0, atol=1e-12)
    assert np.all((w >= -np.pi) & (w < np.pi))
    assert wrap_angle(np.pi) == -np.pi and wrap_angle(-np.pi) == -np.pi  # [−π, π)
    assert wrap_angle(float(a[0] + 4 * np.pi)) == pytest.approx(a[0], abs=1e-12)
    x = ca.SX.sym("x")
    f = ca.Function("w", [x], [wrap_angle(x), ca.jacobian(wrap_angle(x), x)])
    for v in (a[:5] + 2.0 * np.pi * k[:5]):
        val, der = f(v)
        assert float(val) == pytest.approx(float(wrap_angle(float(v))), abs=1e-12)
        assert float(der) == 1.0  # a shift by whole turns: slope one


def test_rotations_of_many_poses_are_each_pose_s_rotation_bit_for_bit():
    """``rotations`` (one mapped Function evaluated into numpy memory) gives, pose by pose, exactly what
    ``rotation`` gives for the pose alone, and an orthonormal matrix with det +1 (a physical law:
    a rotation), for poses over the whole attitude range; no pose is an empty array."""
    from rovctl.vessel import model as model_mod
    from rovctl.vessel.model import rotation, rotations

    rng = np.random.default_rng(5)
    n = 2 * model_mod._ROTATIONS_BLOCK + 57  # two whole blocks and a part of one
    T = np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-np.pi, np.pi, n)])
    R = rotations(T)
    assert R.shape == (n, 3, 3)
    for i in range(n):
        np.testing.assert_array_equal(R[i], rotation(T[i]))
    # orthonormal to 1e-15: a few ulps of products of sines and cosines
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    assert rotations(np.zeros((0, 3))).shape == (0, 3, 3)


def test_rotations_from_several_threads_at_once_are_each_thread_s_own():
    """Threads (a Dask worker's) share the one evaluation buffer of ``rotations`` and take turns: each gets
    the matrices of its own poses, as computed alone."""
    from concurrent.futures import ThreadPoolExecutor

    from rovctl.vessel.model import rotations

    rng = np.random.default_rng(9)
    poses = [rng.uniform(-1.0, 1.0, (3000, 3)) for _ in range(8)]
    alone = [rotations(p).copy() for p in poses]
    with ThreadPoolExecutor(4) as ex:
        together = list(ex.map(lambda p: rotations(p).copy(), poses * 4))
    for i, R in enumerate(together):
        np.testing.assert_array_equal(R, alone[i % 8])


def test_point_force_wrench_is_the_force_and_its_moment_about_the_origin():
    """τ = [f; r × f] against the moment written out by components (m_x = r_y f_z − r_z f_y, …), for numbers and
    for CasADi symbols, which must give the same column."""
    import casadi as ca

    from rovctl.vessel.model import point_force_wrench

    r, f = np.array([0.3, -0.2, 0.1]), np.array([10.0, 5.0, -2.0])
    by_hand = np.array([10.0, 5.0, -2.0, (-0.2) * (-2.0) - 0.1 * 5.0, 0.1 * 10.0 - 0.3 * (-2.0), 0.3 * 5.0 - (-0.2) * 10.0])
    np.testing.assert_allclose(point_force_wrench(r, f), by_hand, rtol=0, atol=1e-15)
    rs, fs = ca.SX.sym("r", 3), ca.SX.sym("f", 3)
    fn = ca.Function("w", [rs, fs], [point_force_wrench(rs, fs)])
    np.testing.assert_array_equal(np.array(fn(r, f)).ravel(), point_force_wrench(r, f))
    np.testing.assert_array_equal(np.array(point_force_wrench(ca.DM(r), f)).ravel(), point_force_wrench(r, f))
