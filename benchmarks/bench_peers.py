"""Benchmark: rovctl's closed loops against plain-numpy peers, in one process (issue 13 item 7).

Reported as simulated seconds per wall second (a real-time factor), medians of interleaved
repeats (peer, rovctl, peer, rovctl, …) so that both sides see the same load on a shared machine:

* ``remus100_peer``: a closed loop in the style of Fossen's Python Vehicle Simulator (PVS,
  github.com/cybergalactic/PythonVehicleSimulator): the REMUS 100 AUV (6 DOF, Fossen 2021 §8.4.2)
  under its depth and heading autopilots, forward Euler at 50 Hz, the log preallocated. PVS's own
  ``main.py`` case 9: z_d = 30 m, ψ_d = 50°, 1525 rpm, a 0.5 m/s current towards 170°, 10 000
  samples (200 s).
* ``survey``: rovctl's default survey (``scenarios/survey.toml``): the loop's own timer
  (``metrics["loop_time_s"]``: the compiled chunks, the draws and the stops — ``real_time_factor``),
  the run (``metrics["wall_time_s"]``: objects, loop, log and metrics, compile excluded —
  ``real_time_factor_run``) and the whole ``run()`` call (``real_time_factor_call``); ratios against
  ``remus100_peer``, whose loop is all it does.
* ``mrac_peer``: the thesis MRAC (thesis (3.1)–(3.6), (3.10)) written in numpy on the Minerva
  thesis model, flying the thesis-simulation mission with the scenario's rates (controller and
  RK4 plant at 100 Hz), its log preallocated; timed over the mission's first
  :data:`MRAC_PEER_WINDOW_S` seconds (the whole mission: 8 of 8 waypoints, see ``mrac_loop``).
  ``mrac_peer_20hz``: the same with the controller at 20 Hz and five RK4 steps of 10 ms between
  samples — less work per simulated second than rovctl's 100 Hz run, so its ratio flatters the
  peer; the like-for-like ratio is against ``mrac_peer``.
* ``thesis_simulation``: rovctl's ``scenarios/thesis_simulation.toml`` the same two ways; ratio
  against ``mrac_peer``.

The peers are BENCHMARK PEERS, not library code: the equations written the way one would in numpy,
so rovctl is compared against an honest hand-written alternative. Their numbers come from PVS's
remus100.py / gnc.py / control.py (Fossen 2021) and from the thesis and minerva-notes.md; the code
is ours. Each peer returns figures that show it flies (final depth and heading, waypoints reached)
next to its speed. Nothing is asserted. Goals (issue 13): the survey loop ≥ 2 000× real time and ≥
10× the numpy peer's; the thesis loop ≥ 5 000×.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3
#: simulated seconds of the thesis mission the numpy MRAC peer flies per repeat: its work per
#: sample is the same in every phase of the mission (one more matrix-vector product while adapting),
#: and the whole mission (≈ 890 s) takes minutes in numpy on a loaded machine
MRAC_PEER_WINDOW_S = 120.0


def _ssa(angle: float) -> float:
    """Smallest signed angle, [−π, π) (the peers' own: they are not rovctl)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R(Θ), zyx Euler angles, body to NED (Fossen 2021 eq. 2.18)."""
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([[cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
                     [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
                     [-st, ct * sf, ct * cf]])


def _euler_rates(phi: float, theta: float) -> np.ndarray:
    """T(Θ), Θ̇ = T ω (Fossen 2021 eq. 2.28)."""
    cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def _skew(a) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


# --------------------------------------------------------------------------------------------
# peer 1: REMUS 100 with depth and heading autopilots, PVS style (50 Hz forward Euler)


class Remus100:
    """The REMUS 100 AUV of PVS (Fossen 2021 §8.4.2; Allen, Vorus and Prestero 2000).

    State: η (6), ν (6) and the actual actuators [δ_r, δ_s (rad), n (rpm)]. Cylinder L = 1.6 m,
    Ø 0.19 m; rigid-body mass of the prolate spheroid, added mass by Lamb's k-factors, linear
    damping from time constants, propeller thrust from linearised Wageningen K_T, K_Q, fin lift,
    hull lift/drag and cross-flow drag (21 strips), current in surge and sway.
    """

    rho, g = 1026.0, 9.81

    def __init__(self, z_ref=30.0, psi_ref_deg=50.0, n_ref=1525.0, V_c=0.5, beta_c_deg=170.0):
        self.z_ref, self.psi_ref, self.n_ref = z_ref, math.radians(psi_ref_deg), n_ref
        self.V_c, self.beta_c = V_c, math.radians(beta_c_deg)
        rho = self.rho
        L, diam = 1.6, 0.19
        a, b = L / 2, diam / 2
        self.L, self.diam = L, diam
        self.S = 0.7 * L * diam                      # 70 % of the rectangle L × Ø
        self.r_bg, self.r_bb = np.array([0.0, 0.0, 0.02]), np.zeros(3)
        self.CD_0 = 0.42 * math.pi * b**2 / self.S   # C_d = 0.42 (Allen et al. 2000)
        m = 4 / 3 * math.pi * rho * a * b**2         # spheroid
        Ix, Iy = 2 / 5 * m * b**2, 1 / 5 * m * (a**2 + b**2)
        H = np.eye(6)
        H[0:3, 3:6] = _skew(self.r_bg).T
        self.MRB = H.T @ np.diag([m, m, m, Ix, Iy, Iy]) @ H   # in the CO
        self.W = self.B = m * self.g
        e = math.sqrt(1 - (b / a) ** 2)
        log = math.log((1 + e) / (1 - e))
        alpha_0 = 2 * (1 - e**2) / e**3 * (0.5 * log - e)
        beta_0 = 1 / e**2 - (1 - e**2) / (2 * e**3) * log
        k1, k2 = alpha_0 / (2 - alpha_0), beta_0 / (2 - beta_0)
        k_prime = e**4 * (beta_0 - alpha_0) / ((2 - e**2) * (2 * e**2 - (2 - e**2) * (beta_0 - alpha_0)))
        self.MA = np.diag([m * k1, m * k2, m * k2, 0.3 * Ix, k_prime * Iy, k_prime * Iy])
        M = self.MRB + self.MA
        self.Minv = np.linalg.inv(M)
        w_roll = math.sqrt(self.W * (self.r_bg[2] - self.r_bb[2]) / M[3, 3])
        w_pitch = math.sqrt(self.W * (self.r_bg[2] - self.r_bb[2]) / M[4, 4])
        # linear damping: T_surge = T_sway = T_heave = 20 s, ζ_roll 0.3, ζ_pitch 0.8, T_yaw 1 s
        self.D0 = np.array([M[0, 0] / 20, M[1, 1] / 20, M[2, 2] / 20, M[3, 3] * 2 * 0.3 * w_roll,
                            M[4, 4] * 2 * 0.8 * w_pitch, M[5, 5] / 1.0])
        # Munk moment and pitch quadratic terms of C_A dropped (no quadratic rotational damping)
        self.CA_mask = np.ones((6, 6))
        for i, j in ((4, 0), (0, 4), (4, 2), (2, 4), (5, 0), (0, 5), (5, 1), (1, 5)):
            self.CA_mask[i, j] = 0.0
        S_fin = 0.00665
        self.fin_r = 0.5 * rho * 2 * S_fin * 0.5     # ½ρ A_r C_L,δr
        self.fin_s = 0.5 * rho * 2 * S_fin * 0.7     # ½ρ A_s C_L,δs
        self.x_r = self.x_s = -a
        # hull lift and drag (Beard and McLain 2012): span Ø, area S, Oswald e = 0.7
        AR = diam**2 / self.S
        self.CL_alpha = math.pi * AR / (1 + math.sqrt(1 + (AR / 2) ** 2))
        self.induced = 1 / (math.pi * 0.7 * AR)
        # cross-flow drag by strip theory: 21 strips of L/20, Hoerner's 2-D C_D at B/2T = 0.5
        cd_2d = np.interp(0.5, [0.4933, 0.5585], [1.2108, 1.0836])
        self.x_strip = -L / 2 + np.arange(21) * (L / 20)
        self.cf = 0.5 * rho * diam * cd_2d * (L / 20)
        self.delta_max, self.n_max, self.T_delta, self.T_n = math.radians(15.0), 1525.0, 0.1, 1.0
        # autopilots: heading integral SMC (Fossen 2021 eq. 16.479) with a 3rd-order reference
        # model; depth by successive loop closure (PI on depth → pitch PID)
        self.K_nomoto, self.T_nomoto = 5.0 / 20.0, 1.0
        self.wn_d, self.zeta_d, self.r_max = 0.1, 1.0, math.radians(5.0)
        self.lam, self.phi_b, self.K_d, self.K_sigma = 0.1, 0.1, 0.5, 0.05
        self.wn_d_z, self.Kp_z, self.T_z = 0.02, 0.1, 100.0
        self.Kp_theta, self.Kd_theta, self.Ki_theta, self.K_w = 5.0, 2.0, 0.3, 5.0
        self.reset()

    def reset(self):
        self.psi_d = self.r_d = self.a_d = self.e_psi_int = 0.0
        self.z_int = self.z_d = self.theta_int = 0.0

    @staticmethod
    def _coriolis(M, nu):
        """C(ν) from M (Fossen 2021 eq. 3.46)."""
        a = M[0:3, 0:3] @ nu[0:3] + M[0:3, 3:6] @ nu[3:6]
        b = M[3:6, 0:3] @ nu[0:3] + M[3:6, 3:6] @ nu[3:6]
        C = np.zeros((6, 6))
        C[0:3, 3:6] = C[3:6, 0:3] = -_skew(a)
        C[3:6, 3:6] = -_skew(b)
        return C

    def autopilot(self, eta, nu, h):
        """[δ_r, δ_s, n] commanded."""
        z, theta, psi = eta[2], eta[4], eta[5]
        w, q, r = nu[2], nu[4], nu[5]
        # depth: low-pass z_d, PI to θ_d, PID on pitch (with heave-velocity feedback)
        f = math.exp(-h * self.wn_d_z)
        self.z_d = f * self.z_d + (1 - f) * self.z_ref
        theta_d = self.Kp_z * ((z - self.z_d) + self.z_int / self.T_z)
        e_theta = _ssa(theta - theta_d)
        delta_s = -self.Kp_theta * e_theta - self.Kd_theta * q - self.Ki_theta * self.theta_int - self.K_w * w
        self.z_int += h * (z - self.z_d)
        self.theta_int += h * e_theta
        # heading: integral sliding mode on the Nomoto model
        e_psi, e_r = _ssa(psi - self.psi_d), r - self.r_d
        lam = self.lam
        v_r_dot = self.a_d - 2 * lam * e_r - lam**2 * e_psi
        v_r = self.r_d - 2 * lam * e_psi - lam**2 * self.e_psi_int
        sigma = e_r + 2 * lam * e_psi + lam**2 * self.e_psi_int
        sw = math.copysign(1.0, sigma) if abs(sigma / self.phi_b) > 1.0 else sigma / self.phi_b
        delta_r = (self.T_nomoto * v_r_dot + v_r - self.K_d * sigma - self.K_sigma * sw) / self.K_nomoto
        self.e_psi_int += h * e_psi
        # 3rd-order reference model, forward Euler, yaw-rate limited
        wn, z3 = self.wn_d, 2 * self.zeta_d + 1
        j_d = wn**3 * (self.psi_ref - self.psi_d) - z3 * wn**2 * self.r_d - z3 * wn * self.a_d
        self.psi_d += h * self.r_d
        self.r_d = min(max(self.r_d + h * self.a_d, -self.r_max), self.r_max)
        self.a_d += h * j_d
        return delta_r, -delta_s, self.n_ref

    def dynamics(self, eta, nu, u_act, u_cmd, h):
        """ν and the actuators one forward-Euler step on; returns (ν_next, u_act_next)."""
        rho = self.rho
        psi = eta[5]
        u_c, v_c = self.V_c * math.cos(self.beta_c - psi), self.V_c * math.sin(self.beta_c - psi)
        nu_r = nu.copy()
        nu_r[0] -= u_c
        nu_r[1] -= v_c
        dnu_c = np.array([nu[5] * v_c, -nu[5] * u_c, 0.0, 0.0, 0.0, 0.0])
        ur, vr, wr = nu_r[0], nu_r[1], nu_r[2]
        alpha = math.atan2(wr, ur)
        U = math.sqrt(nu[0] ** 2 + nu[1] ** 2 + nu[2] ** 2)
        U_r = math.sqrt(ur**2 + vr**2 + wr**2)
        delta_r = min(max(u_act[0], -self.delta_max), self.delta_max)
        delta_s = min(max(u_act[1], -self.delta_max), self.delta_max)
        n = min(max(u_act[2], -self.n_max), self.n_max)
        # propeller: Ø 0.14 m, thrust deduction 0.1, wake 0.056; K_T, K_Q linear in J_a up to 0.6632
        D, n_rps, Va = 0.14, n / 60.0, 0.944 * U
        if n_rps > 0:
            X_prop = rho * D**4 * (0.4566 * abs(n_rps) * n_rps + (0.1798 - 0.4566) / 0.6632 * (Va / D) * abs(n_rps))
            K_prop = rho * D**5 * (0.0700 * abs(n_rps) * n_rps + (0.0312 - 0.0700) / 0.6632 * (Va / D) * abs(n_rps))
        else:
            X_prop = rho * D**4 * 0.4566 * abs(n_rps) * n_rps
            K_prop = rho * D**5 * 0.0700 * abs(n_rps) * n_rps
        C = self._coriolis(self.MRB, nu_r) + self._coriolis(self.MA, nu_r) * self.CA_mask
        d = self.D0.copy()
        d[0:2] *= math.exp(-3 * U_r)  # linear surge/sway damping vanishes where quadratic drag takes over
        # hull lift and drag in the flow axes, rotated by the angle of attack
        CL = self.CL_alpha * alpha
        CD = self.CD_0 + CL**2 * self.induced
        q_dyn = 0.5 * rho * U_r**2 * self.S
        F_drag, F_lift = q_dyn * CD, q_dyn * CL
        ca_, sa_ = math.cos(alpha), math.sin(alpha)
        # cross-flow drag
        vx = vr + self.x_strip * nu_r[5]
        strip = np.abs(vx) * vx
        Y_cf, N_cf = -self.cf * strip.sum(), -self.cf * (self.x_strip * strip).sum()
        # restoring forces (Fossen 2021 eq. 4.6), W = B
        cth, sth, cphi, sphi = math.cos(eta[4]), math.sin(eta[4]), math.cos(eta[3]), math.sin(eta[3])
        W, B, rg, rb = self.W, self.B, self.r_bg, self.r_bb
        gx, gy, gz = rg * W - rb * B
        g = np.array([(W - B) * sth, -(W - B) * cth * sphi, -(W - B) * cth * cphi,
                      -gy * cth * cphi + gz * cth * sphi, gz * sth + gx * cth * cphi, -gx * cth * sphi - gy * sth])
        U_rh2, U_rv2 = ur**2 + vr**2, ur**2 + wr**2
        Y_r = -U_rh2 * self.fin_r * delta_r
        Z_s = -U_rv2 * self.fin_s * delta_s
        tau = np.array([
            0.9 * X_prop - U_rh2 * self.fin_r * delta_r**2 - U_rv2 * self.fin_s * delta_s**2
            - ca_ * F_drag + sa_ * F_lift,
            Y_r + Y_cf,
            Z_s - sa_ * F_drag - ca_ * F_lift,
            K_prop / 10,  # PVS: scaled down by 10 to match experiments
            -self.x_s * Z_s,
            self.x_r * Y_r + N_cf,
        ])
        nu_dot = dnu_c + self.Minv @ (tau - C @ nu_r - d * nu_r - g)
        nu_next = nu + h * nu_dot
        u_next = np.array([delta_r + h * (u_cmd[0] - delta_r) / self.T_delta,
                           delta_s + h * (u_cmd[1] - delta_s) / self.T_delta,
                           n + h * (u_cmd[2] - n) / self.T_n])
        return nu_next, u_next


def remus100_loop(n_samples: int = 10_000, h: float = 0.02, vehicle: Remus100 | None = None) -> dict:
    """PVS's main loop: control, log, vehicle dynamics, then η by Euler with the new ν."""
    v = vehicle or Remus100()
    v.reset()
    eta, nu, u_act = np.zeros(6), np.zeros(6), np.zeros(3)
    log = np.empty((n_samples + 1, 18))
    t0 = time.perf_counter()
    for i in range(n_samples + 1):
        u_cmd = v.autopilot(eta, nu, h)
        log[i, 0:6], log[i, 6:12], log[i, 12:15], log[i, 15:18] = eta, nu, u_cmd, u_act
        nu, u_act = v.dynamics(eta, nu, u_act, u_cmd, h)
        phi, theta, psi = eta[3], eta[4], eta[5]
        eta = eta.copy()
        eta[0:3] += h * (_rotation(phi, theta, psi) @ nu[0:3])
        eta[3:6] += h * (_euler_rates(phi, theta) @ nu[3:6])
    wall = time.perf_counter() - t0
    sim = n_samples * h
    return {"simulated_s": sim, "wall_s": wall, "real_time_factor": sim / wall, "log": log}


# --------------------------------------------------------------------------------------------
# peer 2: the thesis MRAC in numpy on the Minerva thesis model


class MinervaNumpy:
    """The thesis model (2.2), (2.3) and its MRAC (3.1)–(3.6), (3.10) in numpy.

    θ as in the thesis form: the 21 upper-triangle entries of M, D_l, D_q, K_cd diagonals, the
    four restoring moments (W − B, x_gW − x_bB, y_gW − y_bB, z_gW − z_bB) and w: 49 entries.
    """

    UPPER = [(i, j) for i in range(6) for j in range(i, 6)]

    def __init__(self, params):
        p = params
        self.M = np.array(p.M, float)
        self.Minv = np.linalg.inv(self.M)
        self.D_l, self.D_q, self.K_cd = np.array(p.D_l, float), np.array(p.D_q, float), np.array(p.K_cd, float)
        self.eta_cd, self.w = np.array(p.eta_cd, float), np.array(p.w, float)
        rg, rb = np.asarray(p.r_g, float), np.asarray(p.r_b, float)
        self.rest = np.array([p.W - p.B, *(rg * p.W - rb * p.B)])
        self.theta = np.concatenate([[self.M[i, j] for i, j in self.UPPER], self.D_l, self.D_q, self.K_cd,
                                     self.rest, self.w])
        # the regressor's M block: Φ_M[i, c] = a_j, Φ_M[j, c] = a_i for θ_c = M_ij
        self.iu = np.array([i for i, _ in self.UPPER])
        self.ju = np.array([j for _, j in self.UPPER])
        self.cols = np.arange(len(self.UPPER))
        self.off = self.iu != self.ju

    @staticmethod
    def restoring_rows(phi, th):
        """g(η) = G(φ, θ) [W−B, x_gW−x_bB, y_gW−y_bB, z_gW−z_bB] (thesis §2.2.3, Fossen 2021 eq. 4.6)."""
        sth, cth, sphi, cphi = math.sin(th), math.cos(th), math.sin(phi), math.cos(phi)
        return np.array([[sth, 0, 0, 0], [-cth * sphi, 0, 0, 0], [-cth * cphi, 0, 0, 0],
                         [0, 0, -cth * cphi, cth * sphi], [0, cth * cphi, 0, sth], [0, -cth * sphi, -sth, 0]])

    def rhs(self, x, tau):
        """ẋ: η̇ = J(Θ)ν (2.1); M ν̇ = τ + w − D_l ν − D_q|ν|ν − K_cd(η − η_cd) − g(η) (2.2)."""
        eta, nu = x[0:6], x[6:12]
        phi, th, psi = eta[3], eta[4], eta[5]
        sth, cth, sphi, cphi = math.sin(th), math.cos(th), math.sin(phi), math.cos(phi)
        WB, xW, yW, zW = self.rest
        g = np.array([WB * sth, -WB * cth * sphi, -WB * cth * cphi, -yW * cth * cphi + zW * cth * sphi,
                      zW * sth + xW * cth * cphi, -xW * cth * sphi - yW * sth])
        f = tau + self.w - self.D_l * nu - self.D_q * np.abs(nu) * nu - self.K_cd * (eta - self.eta_cd) - g
        out = np.empty(12)
        out[0:3] = _rotation(phi, th, psi) @ nu[0:3]
        out[3:6] = _euler_rates(phi, th) @ nu[3:6]
        out[6:12] = self.Minv @ f
        return out

    def rk4(self, x, tau, h):
        k1 = self.rhs(x, tau)
        k2 = self.rhs(x + 0.5 * h * k1, tau)
        k3 = self.rhs(x + 0.5 * h * k2, tau)
        k4 = self.rhs(x + h * k3, tau)
        return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def regressor(self, eta, nu, a_b):
        """Φ(aᵇ, ν, η), 6 × 49, with Φθ = M aᵇ + D_l ν + D_q|ν|ν + K_cd(η − η_cd) + g(η) − w (3.4)."""
        Phi = np.zeros((6, 49))
        Phi[self.iu, self.cols] = a_b[self.ju]
        Phi[self.ju[self.off], self.cols[self.off]] = a_b[self.iu[self.off]]
        d = np.arange(6)
        Phi[d, 21 + d] = nu
        Phi[d, 27 + d] = np.abs(nu) * nu
        Phi[d, 33 + d] = eta - self.eta_cd
        Phi[:, 39:43] = self.restoring_rows(eta[3], eta[4])
        Phi[d, 43 + d] = -1.0
        return Phi


class NumpyMRAC:
    """τ = Φθ̂ with aⁿ = η̈_d − K_d η̃̇ − K_p η̃, aᵇ = J⁻¹(aⁿ − J̇ν) and θ̂̇ = −ΓΦᵀJ⁻¹s, s = η̃̇ + λ₀η̃,
    frozen while ‖s‖ < Δ (thesis (3.1)–(3.6), (3.10); the sign of minerva-notes.md); θ̂ by forward
    Euler over the controller period."""

    def __init__(self, model: MinervaNumpy, K_p, K_d, lambda_0, Gamma, dead_zone, theta_hat0):
        self.m = model
        self.K_p, self.K_d, self.lam = (np.asarray(v, float) for v in (K_p, K_d, lambda_0))
        self.Gamma, self.dead_zone = float(Gamma), float(dead_zone)
        self.theta_hat = np.array(theta_hat0, float)
        self.n_steps = self.n_adapting = 0

    def step(self, x, eta_d, eta_dot_d, eta_ddot_d, h):
        eta, nu = x[0:6], x[6:12]
        phi, th, psi = eta[3], eta[4], eta[5]
        R, T = _rotation(phi, th, psi), _euler_rates(phi, th)
        e = eta - eta_d
        e[5] = _ssa(e[5])
        eta_dot = np.concatenate([R @ nu[0:3], T @ nu[3:6]])
        e_dot = eta_dot - eta_dot_d
        a_n = eta_ddot_d - self.K_d * e_dot - self.K_p * e
        # J̇ν: Ṙ v = R (ω × v); Ṫ ω = (∂T/∂φ φ̇ + ∂T/∂θ θ̇) ω
        sf, cf, st, ct, tt = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.tan(th)
        dphi, dth = eta_dot[3], eta_dot[4]
        dT = (np.array([[0, cf * tt, -sf * tt], [0, -sf, -cf], [0, cf / ct, -sf / ct]]) * dphi
              + np.array([[0, sf / ct**2, cf / ct**2], [0, 0, 0], [0, sf * st / ct**2, cf * st / ct**2]]) * dth)
        (u, v, w), (p, q, r) = nu[0:3], nu[3:6]
        Jdot_nu = np.concatenate([R @ np.array([q * w - r * v, r * u - p * w, p * v - q * u]), dT @ nu[3:6]])
        Tinv = np.array([[1, 0, -st], [0, cf, ct * sf], [0, -sf, ct * cf]])
        d = a_n - Jdot_nu
        a_b = np.concatenate([R.T @ d[0:3], Tinv @ d[3:6]])
        Phi = self.m.regressor(eta, nu, a_b)
        tau = Phi @ self.theta_hat
        s = e_dot + self.lam * e
        self.n_steps += 1
        if math.sqrt(s @ s) >= self.dead_zone:
            self.n_adapting += 1
            Jinv_s = np.concatenate([R.T @ s[0:3], Tinv @ s[3:6]])
            self.theta_hat = self.theta_hat - h * self.Gamma * (Phi.T @ Jinv_s)
        return tau


def _numpy_waypoint_reference(wp, U_r, T_U, T_z, omega, zeta, acceptance, head_tol, depth_tol):
    """The thesis waypoint guidance (§4.1.1, §4.2) in numpy: ψ_r towards waypoint k, an acceptance
    cylinder where U_r = 0 and ψ_r holds the next leg's bearing until heading and depth settle,
    reference models (4.1), (4.6), (4.7) by forward Euler. Returns a step(eta, h) closure giving
    (η_d, η̇_d, η̈_d, done, reached)."""
    st = {"k": 0, "inside": False, "done": False, "psi_r": 0.0, "reached": 0, "x": None, "y": 0.0,
          "psi": 0.0, "r": 0.0, "U": 0.0, "z": 0.0}

    def step(eta, h):
        if st["x"] is None:
            st.update(x=eta[0], y=eta[1], z=eta[2], psi=eta[5])
        k = st["k"]
        wx, wy, wz = wp[k]
        U_ref = 0.0
        if not st["done"]:
            dx, dy = wx - eta[0], wy - eta[1]
            if not st["inside"] and math.hypot(dx, dy) < acceptance:
                st["inside"] = True
                st["psi_r"] = (math.atan2(wp[k + 1][1] - wy, wp[k + 1][0] - wx) if k + 1 < len(wp)
                               else math.atan2(dy, dx))
            if not st["inside"]:
                st["psi_r"], U_ref = math.atan2(dy, dx), U_r
            elif abs(_ssa(eta[5] - st["psi_r"])) < head_tol and abs(eta[2] - wz) < depth_tol:
                st["reached"] += 1
                if k + 1 < len(wp):
                    st["k"], st["inside"] = k + 1, False
                else:
                    st["done"] = True
        psi_r = st["psi"] + _ssa(st["psi_r"] - st["psi"])  # unwrapped towards ψ_d
        psi, r, U, z = st["psi"], st["r"], st["U"], st["z"]
        rdot = omega**2 * (psi_r - psi) - 2 * zeta * omega * r
        Udot = (U_ref - U) / T_U
        zdot = (wz - z) / T_z
        c, s = math.cos(psi), math.sin(psi)
        eta_d = np.array([st["x"], st["y"], z, 0.0, 0.0, psi])
        eta_dot_d = np.array([U * c, U * s, zdot, 0.0, 0.0, r])
        eta_ddot_d = np.array([Udot * c - U * r * s, Udot * s + U * r * c, -zdot / T_z, 0.0, 0.0, rdot])
        st["x"] += h * U * c
        st["y"] += h * U * s
        st["psi"], st["r"], st["U"], st["z"] = psi + h * r, r + h * rdot, U + h * Udot, z + h * zdot
        return eta_d, eta_dot_d, eta_ddot_d, st["done"], st["reached"]

    return step


def mrac_loop(scenario_path: Path, controller_dt: float | None = None, max_duration: float | None = None) -> dict:
    """The thesis-simulation mission flown by the numpy MRAC on the numpy thesis model.

    Rates, gains, waypoints, start and heave limit from the scenario file (so the peer does the
    work rovctl's run does per simulated second); the plant takes RK4 steps of ``plant_dt`` between
    controller samples. Runs until the last waypoint is reached plus ``settle_time``, or
    ``duration``."""
    from rovctl.mission.scenario import load_scenario  # the numbers only; the loop is numpy

    s = load_scenario(scenario_path)
    g = s.guidance
    h_c = float(controller_dt or s.controller_dt)
    n_sub = max(1, round(h_c / s.plant_dt))
    h_p = h_c / n_sub
    model = MinervaNumpy(s.params)
    c = s.mrac
    ctrl = NumpyMRAC(model, c.K_p, c.K_d, c.lambda_0, c.Gamma["M"], c.dead_zone, model.theta)
    wp = np.asarray(g.waypoints, float)
    ref = _numpy_waypoint_reference(wp, g.U_r, g.T_U, g.T_z, g.omega, g.zeta, g.acceptance_radius,
                                    math.radians(g.heading_tolerance_deg), g.depth_tolerance)
    tau_max = np.asarray(s.plant.tau_max, float)
    duration = float(max_duration or s.duration)
    n_max = int(round(duration / h_c))
    x = np.concatenate([np.asarray(s.eta0, float), np.asarray(s.nu0, float)])
    log = np.empty((n_max + 1, 1 + 12 + 6 + 6 + 49))  # t, x, τ, η_d, θ̂
    t_done, k = None, 0
    t0 = time.perf_counter()
    for k in range(n_max + 1):
        t = k * h_c
        eta_d, eta_dot_d, eta_ddot_d, done, reached = ref(x[0:6], h_c)
        tau = np.clip(ctrl.step(x, eta_d, eta_dot_d, eta_ddot_d, h_c), -tau_max, tau_max)
        log[k, 0], log[k, 1:13], log[k, 13:19], log[k, 19:25], log[k, 25:] = t, x, tau, eta_d, ctrl.theta_hat
        if done and t_done is None:
            t_done = t
        if t_done is not None and t >= t_done + s.settle_time:
            break
        for _ in range(n_sub):
            x = model.rk4(x, tau, h_p)
        if not np.all(np.isfinite(x)):
            break
    wall = time.perf_counter() - t0
    sim = k * h_c
    err = log[: k + 1, 1:4] - log[: k + 1, 19:22]
    return {"simulated_s": sim, "wall_s": wall, "real_time_factor": sim / wall, "controller_hz": 1 / h_c,
            "plant_rk4_hz": 1 / h_p, "waypoints_reached": int(reached), "waypoints_total": len(wp),
            "rms_position_error_m": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
            "adapting_fraction": ctrl.n_adapting / max(1, ctrl.n_steps), "finite": bool(np.all(np.isfinite(x)))}


# --------------------------------------------------------------------------------------------
# rovctl's own loops


def _rovctl_run(path: Path, overrides: dict | None = None) -> dict:
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import run

    sc = load_scenario(path, overrides=overrides)
    t0 = time.perf_counter()
    res = run(sc)
    call = time.perf_counter() - t0
    m = res.metrics
    sim, loop, wall = float(m["duration_s"]), float(m.get("loop_time_s", m["wall_time_s"])), float(m["wall_time_s"])
    return {"simulated_s": sim, "loop_wall_s": loop, "run_wall_s": wall, "call_wall_s": call,
            "real_time_factor": sim / loop, "real_time_factor_run": sim / wall,
            "real_time_factor_call": sim / call, "engine": m.get("engine"),
            "waypoints_reached": m.get("waypoints_reached"), "rms_position_error_m": m.get("rms_position_error_m")}


def _median(rows: list[dict], key: str) -> float:
    return float(np.median([r[key] for r in rows]))


def _summary(rows: list[dict], keys) -> dict:
    out = {k: _median(rows, k) for k in keys}
    out["all_real_time_factor"] = [r["real_time_factor"] for r in rows]
    for k, v in rows[-1].items():
        if k not in out and k != "log" and not isinstance(v, np.ndarray):
            out[k] = v
    return out


def run(repeats: int = REPEATS) -> dict:
    survey = ROOT / "scenarios" / "survey.toml"
    thesis = ROOT / "scenarios" / "thesis_simulation.toml"
    # warm-up: the compiled-code cache, imports, the first-call costs of both sides
    short = {"scenario": {"duration": 2.0}}  # the same compiled code, keyed by model and rates
    _rovctl_run(thesis, short)
    _rovctl_run(survey, short)
    remus100_loop(500)
    mrac_loop(thesis, max_duration=5.0)

    rows = {"remus100_peer": [], "survey": [], "mrac_peer": [], "mrac_peer_20hz": [], "thesis_simulation": []}
    for _ in range(repeats):  # interleaved: each pair sees the same load
        rows["remus100_peer"].append(remus100_loop())
        rows["survey"].append(_rovctl_run(survey))
        rows["mrac_peer"].append(mrac_loop(thesis, max_duration=MRAC_PEER_WINDOW_S))
        rows["mrac_peer_20hz"].append(mrac_loop(thesis, controller_dt=0.05, max_duration=MRAC_PEER_WINDOW_S))
        rows["thesis_simulation"].append(_rovctl_run(thesis))
    peer_keys = ("simulated_s", "wall_s", "real_time_factor")
    own_keys = ("simulated_s", "loop_wall_s", "run_wall_s", "call_wall_s", "real_time_factor",
                "real_time_factor_run", "real_time_factor_call")
    out = {
        "remus100_peer": _summary(rows["remus100_peer"], peer_keys),
        "survey": _summary(rows["survey"], own_keys),
        "mrac_peer": _summary(rows["mrac_peer"], peer_keys),
        "mrac_peer_20hz": _summary(rows["mrac_peer_20hz"], peer_keys),
        "thesis_simulation": _summary(rows["thesis_simulation"], own_keys),
    }
    last = rows["remus100_peer"][-1]["log"]
    out["remus100_peer"].update(final_depth_m=float(last[-1, 2]), final_heading_deg=math.degrees(last[-1, 5]),
                                final_surge_m_s=float(last[-1, 6]))
    ratio = {
        "survey_loop_vs_remus100_peer": out["survey"]["real_time_factor"] / out["remus100_peer"]["real_time_factor"],
        "survey_run_vs_remus100_peer": out["survey"]["real_time_factor_run"] / out["remus100_peer"]["real_time_factor"],
        "survey_call_vs_remus100_peer": out["survey"]["real_time_factor_call"] / out["remus100_peer"]["real_time_factor"],
        "thesis_loop_vs_mrac_peer": out["thesis_simulation"]["real_time_factor"] / out["mrac_peer"]["real_time_factor"],
        "thesis_call_vs_mrac_peer": out["thesis_simulation"]["real_time_factor_call"] / out["mrac_peer"]["real_time_factor"],
        "thesis_loop_vs_mrac_peer_20hz": (out["thesis_simulation"]["real_time_factor"]
                                          / out["mrac_peer_20hz"]["real_time_factor"]),
    }
    out["ratios_rovctl_over_peer"] = ratio
    out["goals"] = {
        "survey loop >= 2000x real time": out["survey"]["real_time_factor"] >= 2000.0,
        "survey loop >= 10x the numpy peer": ratio["survey_loop_vs_remus100_peer"] >= 10.0,
        "thesis loop >= 5000x real time": out["thesis_simulation"]["real_time_factor"] >= 5000.0,
    }
    return out


if __name__ == "__main__":  # pragma: no cover - a quick look
    import json

    print(json.dumps(run(), indent=2, default=float))
