"""Excitation manoeuvres for system identification: a multi-sine reference in every DOF.

A log that identifies θ must excite what θ multiplies: accelerations in every DOF for M, velocities
of both signs and several amplitudes for D_l and D_q, attitude for the restoring terms, position
for K_cd. :class:`ExcitationReference` is a guidance object (the same stepping verb as
:mod:`rovctl.guidance`) whose reference is

    η_d,i(t) = η₀,i + Σ_k A_i,k sin(2π f_k t + φ_i,k),    i = 1 … 6,

with incommensurate frequencies f_k, seeded phases φ, and η̇_d, η̈_d its analytic derivatives; the
controller (MRAC, NMPC) tracks it and the closed-loop log feeds ``rovctl identify``. Amplitudes ramp
in over ``ramp_time`` (a raised cosine) so the manoeuvre starts at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..config import REQUIRED, Schema, integer, number, vector
from ..guidance import Reference

__all__ = ["EXCITATION", "ExcitationConfig", "ExcitationReference", "multisine_function",
           "excitation_reference_function"]


@dataclass(frozen=True)
class ExcitationConfig:
    """The scenario's ``[excitation]`` table.

    Attributes
    ----------
    amplitude : ndarray, shape (6,)
        Peak amplitude of each DOF's excursion, m and rad (split evenly over the frequencies).
    frequencies : ndarray
        Hz, one set shared by every DOF (incommensurate, so the DOFs do not lock together).
    ramp_time : float
        s, raised-cosine fade-in of the amplitudes.
    seed : int
        Seeds the phases (with the DOF index), independently of the scenario's noise seed.
    """

    amplitude: np.ndarray
    frequencies: np.ndarray
    ramp_time: float = 20.0
    seed: int = 0

    @classmethod
    def from_dict(cls, d, source) -> "ExcitationConfig":
        """Validate an ``[excitation]`` table (:data:`EXCITATION`)."""
        return cls(**EXCITATION.parse(d, source))

    def to_dict(self) -> dict:
        """The table with every default filled in."""
        return EXCITATION.dump(self)


EXCITATION = Schema("excitation", {
    "amplitude": vector(6, REQUIRED, "peak excursion per DOF (split over the frequencies)", unit="m, rad", ge=0.0,
                        broadcast=True),
    "frequencies": vector(None, [0.013, 0.031, 0.067, 0.11], "shared by every DOF, incommensurate", unit="Hz",
                          gt=0.0),
    "ramp_time": number(20.0, "raised-cosine fade-in of the amplitudes", unit="s", ge=0.0),
    "seed": integer(0, "seeds the phases (independent of the scenario's seed)", ge=0),
}, doc="multi-sine identification manoeuvre (instead of [guidance])")
"""The ``[excitation]`` table, declared once."""


def multisine_function(n_freq: int) -> ca.Function:
    """The manoeuvre's law, once: ``multisine(t, A[6 x nf], phi[6 x nf], omega[nf], eta0[6], ramp) ->
    (eta_d, eta_dot_d, eta_ddot_d)``.

    η_d = η₀ + r(t)·Σ_k A_k sin(ω_k t + φ_k), r the raised cosine 0.5 − 0.5 cos(πt/T) for t < T (else 1),
    with η̇_d and η̈_d its exact time derivatives (``ca.jacobian`` in t). :class:`ExcitationReference` steps
    it; :mod:`rovctl.studies.excitation_design` composes it with the model's inverse dynamics.
    """
    t = ca.SX.sym("t")
    A = ca.SX.sym("A", 6, n_freq)
    phi = ca.SX.sym("phi", 6, n_freq)
    w = ca.SX.sym("omega", n_freq)
    eta0 = ca.SX.sym("eta0", 6)
    T = ca.SX.sym("ramp")
    s = ca.sum2(A * ca.sin(ca.repmat(w.T, 6, 1) * t + phi))
    r = ca.if_else(t < T, 0.5 - 0.5 * ca.cos(ca.pi * t / ca.fmax(T, 1e-9)), 1.0)
    eta = eta0 + r * s
    eta_dot = ca.jacobian(eta, t)
    eta_ddot = ca.jacobian(eta_dot, t)
    return ca.Function("multisine", [t, A, phi, w, eta0, T], [eta, eta_dot, eta_ddot],
                       ["t", "A", "phi", "omega", "eta0", "ramp"], ["eta_d", "eta_dot_d", "eta_ddot_d"])


def excitation_reference_function(amplitude, phase, omega, eta0, ramp_time: float, J_inverse,
                                  name: str = "excitation_reference") -> ca.Function:
    """The manoeuvre's reference at time t as one step Function, its constants baked in.

    ``excitation_reference(t) -> ref[28]`` laid out as :data:`rovctl.guidance.reference.REFERENCE_NAMES`:
    η_d, η̇_d, η̈_d from :func:`multisine_function` (amplitudes ``amplitude`` (6, nf), phases ``phase``
    (6, nf), ``omega`` (nf,) rad/s about ``eta0`` with the ``ramp_time`` fade-in), ν_d = J(Θ_d)⁻¹η̇_d with
    the kinematics ``J_inverse`` (Θ ↦ J(Θ)⁻¹, a Function), waypoint 0, not on a line, never done.
    :class:`ExcitationReference` calls it (the Python engine); the compiled engine composes it with the
    sample's time as an input.
    """
    t = ca.SX.sym("t")
    omega = np.asarray(omega, float).reshape(-1)
    eta_d, eta_dot_d, eta_ddot_d = multisine_function(omega.size)(
        t, ca.DM(np.asarray(amplitude, float)), ca.DM(np.asarray(phase, float)), ca.DM(omega),
        ca.DM(np.asarray(eta0, float)), float(ramp_time))
    nu_d = ca.mtimes(J_inverse(eta_d[3:6]), eta_dot_d)  # ν_d = J(Θ_d)⁻¹ η̇_d
    ref = ca.vertcat(eta_d, eta_dot_d, eta_ddot_d, nu_d, 0.0, 0.0, 0.0, 0.0)
    return ca.Function(name, [t], [ref], ["t"], ["ref"])


class _NumericKinematics(ca.Callback):
    """A numeric Θ ↦ J(Θ)⁻¹ (any callable returning a 6 × 6 array) as a Function for
    :func:`excitation_reference_function` (evaluated in Python; the engines pass the model's own
    ``VesselModel.J_inverse``, which compiles)."""

    def __init__(self, J_inverse):
        ca.Callback.__init__(self)
        self._J = J_inverse
        self.construct("J_inverse_numeric", {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(3, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(6, 6)

    def eval(self, args):
        return [ca.DM(np.asarray(self._J(np.array(args[0]).ravel()), float))]


class ExcitationReference:
    """A multi-sine reference about the initial pose: ``step(t, dt, eta, nu, z_ref=None) -> Reference``.

    Parameters
    ----------
    config : ExcitationConfig
    eta0 : array_like, shape (6,)
        The pose the manoeuvre is centred on.
    J_inverse : casadi.Function or callable
        Θ ↦ J(Θ)⁻¹ (6 × 6), the model's kinematics (``VesselModel.J_inverse``), for ν_d; a plain
        callable is evaluated numerically (and cannot be composed into compiled code).

    Attributes
    ----------
    function : casadi.Function
        The law, :func:`excitation_reference_function` of this manoeuvre: what :meth:`step` calls.
    """

    waypoints = np.zeros((0, 3))
    waypoints_reached = 0
    state = np.zeros(0)  # no state: the reference is a function of time

    def __init__(self, config: ExcitationConfig, eta0, J_inverse):
        self.config = config
        self._J_inverse = J_inverse if isinstance(J_inverse, ca.Function) else _NumericKinematics(J_inverse)
        self.eta0 = np.asarray(eta0, float).copy()
        rng = np.random.default_rng(config.seed)
        nf = config.frequencies.size
        self._w = 2 * np.pi * config.frequencies  # rad/s, (nf,)
        self._phase = rng.uniform(0, 2 * np.pi, size=(6, nf))
        self._amp = (config.amplitude / nf)[:, None] * np.ones((6, nf))
        self.function = excitation_reference_function(self._amp, self._phase, self._w, self.eta0, config.ramp_time,
                                                      self._J_inverse)
        self._call = None

    def step(self, t: float, dt: float, eta, nu=None, z_ref=None) -> Reference:
        """The multi-sine reference at ``t`` (:attr:`function`: :func:`multisine_function`, ν_d = J⁻¹η̇_d)."""
        from ..guidance.reference import reference_from_vector

        if self._call is None:  # bound to numpy buffers: no DM round trip per sample
            from ..guidance.stepping import _Bound

            self._call = _Bound(self.function)
        self._call.ins[0][0] = t
        return reference_from_vector(self._call()[0])
