"""The umbilical: a lumped-mass MoorDyn line, and the thesis spring model for comparison.

The truth plant (issue 7) applies the umbilical's force and moment to the ROV as the body-frame
external force ``tau_ext`` of :meth:`rovctl.vessel.model.VesselModel.dynamics_env`. Two models share one
stepping verb, ``step(dt, eta, nu) -> tau_ext (6,)``:

* :class:`MoorDynUmbilical` — the tether as a lumped-mass line (MoorDyn v2, Hall & Goupee 2015):
  ``segments`` elastic segments with axial stiffness EA, internal damping, wet weight, and Morison
  drag and added mass on the velocity *relative to the current*. The upper end is a fixed point at
  the ship (``top``, NED); the lower end is a kinematically *coupled* point that rovctl moves to the
  ROV's attachment point every plant step. MoorDyn integrates the line with its own internal step
  (``time_step``) and returns the line's force on the coupled point.
* :class:`SpringUmbilical` — the thesis model, the position-mooring force −K_cd(η − η_cd)
  (thesis (2.2), §2.2.4) that the controllers keep.

The ``[umbilical]`` table of a vessel file (``VesselParameters.extra["umbilical"]``) configures the
MoorDyn line; :class:`UmbilicalConfig` lists its keys, units and defaults, and docs/umbilical.md
documents the set-up. :func:`compare_forces` flies a scripted trajectory through both models and
plots their forces (``python -m rovctl.world.umbilical --model models/minerva.toml --out FILE.png``).

Frames
------
MoorDyn's global frame has z up with the free surface at z = 0. rovctl maps NED to it with the
proper rotation diag(1, −1, −1) (x north, y west, z up); positions, velocities and forces transform
alike. The line's force on the ROV, f_n (NED), enters the body frame as

    τ_ext = [R(Θ)ᵀ f_n ; r_att × R(Θ)ᵀ f_n]        (Fossen 2011 eq. 2.18 for R; moment about CO)

with r_att the attachment point in the body frame.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from ..config import Field, Schema, boolean, integer, number, vector
from ..errors import InputError, ModelError
from ..vessel.model import point_force_wrench, rotation
from ..vessel.params import VesselParameters

__all__ = [
    "UMBILICAL",
    "UmbilicalConfig",
    "MoorDynUmbilical",
    "SpringUmbilical",
    "write_moordyn_input",
    "attachment_kinematics",
    "scripted_trajectory",
    "compare_forces",
    "plot_force_comparison",
    "NED_TO_MOORDYN",
    "SEABED_OMEGA_DT",
    "STABILITY_MARGIN",
    "rk_stable_omega_dt",
]

#: NED → MoorDyn (x north, y west, z up): a rotation by π about x, its own inverse.
NED_TO_MOORDYN = np.diag([1.0, -1.0, -1.0])
NED_TO_MOORDYN.setflags(write=False)

#: The seabed contact's natural frequency times MoorDyn's internal step, ω_c·dtM, when rovctl derives
#: kBot and cBot (critically damped contact): a factor 4 inside the RK2/Heun/Euler limit ω·dt = 2 of
#: a critically damped mode, a factor 2–3 inside the measured one (docs/umbilical.md, "Seabed contact").
SEABED_OMEGA_DT = 0.5

#: Fraction of the linear stability bound a configuration may use: MoorDyn lines were measured to
#: diverge at 0.78–0.9 of the bound (a jerked or slack line, the unilateral contact), never below 0.78.
STABILITY_MARGIN = 0.75

#: Stability polynomials R(z) of MoorDyn's explicit schemes on ẏ = λy, z = λ·dtM. Any two-stage
#: second-order Runge–Kutta (MoorDyn's RK2, Heun) has R = 1 + z + z²/2 (Hairer & Wanner 1996, IV.2).
_STABILITY_POLYNOMIALS = {
    "euler": (1.0, 1.0),
    "heun": (1.0, 1.0, 0.5),
    "rk2": (1.0, 1.0, 0.5),
    "rk4": (1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0),
}


def rk_stable_omega_dt(zeta: float, scheme: str = "RK2") -> float | None:
    """Largest ω·dt at which an explicit scheme integrates a damped oscillator without growth.

    The mode ẍ + 2ζω ẋ + ω² x = 0 has eigenvalues λ = ω(−ζ ± √(ζ² − 1)); the scheme is stable while
    |R(λ dt)| ≤ 1 for both. For ζ ≥ 1 the fast real eigenvalue ω(ζ + √(ζ² − 1)) sets the limit,
    so ω·dt ≤ 2/(ζ + √(ζ² − 1)) for RK2: a heavily over-damped contact (large cBot) needs a tiny step.

    Parameters
    ----------
    zeta : float
        Damping ratio, ≥ 0.
    scheme : str
        MoorDyn scheme name (Euler, Heun, RK2, RK4; case-insensitive).

    Returns
    -------
    float or None
        The bound on ω·dt (bisection to 1e-9 relative), None for a scheme without a known polynomial
        (implicit and multistep schemes are not checked).
    """
    coeffs = _STABILITY_POLYNOMIALS.get(scheme.lower())
    if coeffs is None:
        return None
    if zeta >= 1.0:
        lam = np.array([-(zeta - math.sqrt(zeta * zeta - 1.0)), -(zeta + math.sqrt(zeta * zeta - 1.0))], dtype=complex)
    else:
        lam = np.array([complex(-zeta, math.sqrt(1.0 - zeta * zeta))])

    def grows(x: float) -> bool:
        z = lam * x
        return bool(np.max(np.abs(sum(c * z**k for k, c in enumerate(coeffs)))) > 1.0 + 1e-12)

    hi = 1e-3
    while not grows(hi):  # the explicit schemes' regions are bounded: this ends
        hi *= 2.0
        if hi > 1e3:  # pragma: no cover - only for a region that is not bounded
            return math.inf
    lo = 0.0
    while hi - lo > 1e-9 * hi:  # the first growth along the ray (the regions are star-shaped here)
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if grows(mid) else (mid, hi)
    return lo


def _time_scheme(v, source, key) -> str:
    if not isinstance(v, str) or not v.isalnum():
        raise InputError(f"must be a MoorDyn time scheme name, got {v!r}", source, key)
    return v


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


UMBILICAL = Schema("umbilical", {
    "attachment": vector(3, [0.0, 0.0, -0.4], "attachment point on the ROV, body frame", unit="m", convert=_ro),
    "top": vector(3, [0.0, 0.0, 0.0], "upper (ship) end, NED, held fixed", unit="m", convert=_ro),
    "length": number(150.0, "unstretched length", unit="m", gt=0.0),
    "diameter": number(0.025, "volume-equivalent diameter", unit="m", gt=0.0),
    "mass_per_length": number(0.6, "mass per length in air (or give density)", unit="kg/m", gt=0.0),
    "density": number(None, "material density instead of mass_per_length", unit="kg/m³", gt=0.0),
    "EA": number(1.0e6, "axial stiffness", unit="N", gt=0.0),
    "damping_ratio": number(0.8, "internal axial damping, fraction of critical", ge=0.0),
    "cd_normal": number(1.2, "normal drag coefficient", ge=0.0),
    "cd_axial": number(0.008, "axial drag coefficient", ge=0.0),
    "ca_normal": number(1.0, "normal added-mass coefficient", ge=0.0),
    "ca_axial": number(0.0, "axial added-mass coefficient", ge=0.0),
    "segments": integer(40, "lumped-mass segments", ge=1),
    "time_step": number(1e-3, "MoorDyn internal step", unit="s", gt=0.0),
    "water_depth": number(1000.0, "depth of a flat seabed", unit="m", gt=0.0),
    "seabed_stiffness": number(None, "seabed contact stiffness MoorDyn kBot (derived from the line and time_step if omitted)",
                               unit="Pa/m", gt=0.0),
    "seabed_damping": number(None, "seabed contact damping MoorDyn cBot (critical if omitted)", unit="Pa·s/m", ge=0.0),
    "water_density": number(1025.0, "sea water density", unit="kg/m³", gt=0.0),
    "gravity": number(9.81, "gravity", unit="m/s²", gt=0.0),
    "relative_current": boolean(True, "apply the NED current to the line's drag"),
    "settle_time": number(300.0, "line integrated with the ROV held at η₀ before the start", unit="s", ge=0.0),
    "time_scheme": Field("any", "RK2", "MoorDyn integrator", parser=_time_scheme, text="MoorDyn scheme name"),
    "ic_threshold": number(1e-3, "MoorDyn threshIC of the static initial shape", gt=0.0),
    "ic_max_time": number(120.0, "MoorDyn TmaxIC", unit="s", gt=0.0),
}, doc="the MoorDyn tether")
"""The ``[umbilical]`` table, declared once."""


@dataclass(frozen=True)
class UmbilicalConfig:
    """The MoorDyn tether, from the ``[umbilical]`` table of a vessel file.

    Defaults describe a 150 m, 25 mm ROV umbilical with an aramid strength member, nearly neutral in
    sea water (wet weight ≈ 0.95 N/m). All SI.

    Attributes
    ----------
    attachment : ndarray, shape (3,)
        Attachment point on the ROV in the body frame, m. Default [0, 0, −0.4] (on top, above CO).
    top : ndarray, shape (3,)
        Upper end (ship) in NED, m; held fixed. Default [0, 0, 0], which is also the thesis η_cd.
    length : float
        Unstretched length, m. Default 150.
    diameter : float
        Volume-equivalent diameter, m. Default 0.025.
    mass_per_length : float
        Mass per unit length in air, kg/m. Default 0.6. A file may give ``density`` (kg/m³)
        instead; then mass_per_length = density·π d²/4.
    EA : float
        Axial stiffness, N. Default 1e6.
    damping_ratio : float
        Internal axial damping as a fraction of critical (MoorDyn's BA = −ζ). Default 0.8.
    cd_normal, cd_axial : float
        Drag coefficients, normal (on d·l) and axial (on π d·l). Defaults 1.2 and 0.008.
    ca_normal, ca_axial : float
        Added-mass coefficients. Defaults 1.0 and 0.0.
    segments : int
        Number of lumped-mass segments. Default 40.
    time_step : float
        MoorDyn's internal step, s. Default 1e-3: for the default line at 40 segments, 4e-3 diverges,
        2e-3 and 1e-3 give forces within 0.01 % of 5e-4 (docs/umbilical.md).
    water_depth : float
        Depth of a flat seabed, m. Default 1000.
    seabed_stiffness, seabed_damping : float or None
        MoorDyn's kBot (Pa/m) and cBot (Pa·s/m): the contact force on a node is
        (kBot·δ − cBot·ż)·d·l_node for a penetration δ. Omitted (the default), rovctl derives them
        so that the contact mode is critically damped with ω_c·time_step = :data:`SEABED_OMEGA_DT`
        (see :attr:`seabed_contact`); MoorDyn's own defaults (3e6, 3e5) make the contact of a light
        cable ≈ 18× over-damped and unstable above ≈ 1.6e-4 s (on the line's dry mass) (docs/umbilical.md, "Seabed contact").
    water_density, gravity : float
        Default 1025 kg/m³, 9.81 m/s².
    relative_current : bool
        Apply the NED current to the line's Morison drag (MoorDyn external water kinematics,
        WaveKin = 1, uniform over the line). Default true.
    settle_time : float
        Seconds the line is integrated with the ROV held at η₀ (in the initial current) before the
        simulation starts. MoorDyn's static initial shape ignores the current (its stationary solver
        takes no externally set water kinematics), and a 150 m line takes minutes to be swept into
        shape: in 0.3 m/s cross-current the ROV-end pull is 29 N after 60 s, 38 N after 250 s and
        38.5 N after 300 s. Default 300 (≈ 2 s of wall time at the default internal step).
    time_scheme : str
        MoorDyn integrator. Default "RK2" (MoorDyn-C's default).
    ic_threshold, ic_max_time : float
        MoorDyn's ``threshIC`` and ``TmaxIC`` for the static initial shape. Defaults 1e-3 and 120 s
        (MoorDyn's); 1e-6 brings the static shape to the catenary within 0.03 % at 40 segments
        (tests/test_umbilical.py) at ≈ 1.5 s of solve instead of ≈ 0.2 s.
    """

    attachment: np.ndarray
    top: np.ndarray
    length: float = 150.0
    diameter: float = 0.025
    mass_per_length: float = 0.6
    EA: float = 1.0e6
    damping_ratio: float = 0.8
    cd_normal: float = 1.2
    cd_axial: float = 0.008
    ca_normal: float = 1.0
    ca_axial: float = 0.0
    segments: int = 40
    time_step: float = 1e-3
    water_depth: float = 1000.0
    seabed_stiffness: float | None = None
    seabed_damping: float | None = None
    water_density: float = 1025.0
    gravity: float = 9.81
    relative_current: bool = True
    settle_time: float = 300.0
    time_scheme: str = "RK2"
    ic_threshold: float = 1e-3
    ic_max_time: float = 120.0
    source: str = "<dict>"

    @property
    def wet_weight_per_length(self) -> float:
        """w = (m_l − ρ π d²/4)·g, N/m (positive: the line sinks)."""
        return (self.mass_per_length - self.water_density * math.pi * self.diameter**2 / 4.0) * self.gravity

    @property
    def seabed_contact(self) -> tuple[float, float]:
        """(kBot Pa/m, cBot Pa·s/m) passed to MoorDyn.

        A node resting on the seabed is a mass m·l on a spring kBot·d·l and a dashpot cBot·d·l
        (MoorDyn's Line.cpp), so its contact mode has, independently of the segment length,

            ω_c² = kBot·d / m,   2 ζ_c ω_c = cBot·d / m,

        with m the line's mass per length in air, m_l. (MoorDyn's node mass adds ρ C_an π d²/4 of
        added mass normal to the line, but the measured stability limits follow m_l, not m_l plus
        added mass: docs/umbilical.md. m_l is the lower bound on the node's inertia, so the bound is
        the safe one.) Derived values: ω_c = SEABED_OMEGA_DT / time_step and ζ_c = 1 (critical: no
        bounce); a given kBot keeps its ω_c and gets the critical cBot. The static penetration is
        w/(m_l ω_c²): 6 µm for the default line at 1e-3 s.
        """
        m_n, d = self.mass_per_length, self.diameter
        kb = self.seabed_stiffness
        if kb is None:
            kb = m_n * (SEABED_OMEGA_DT / self.time_step) ** 2 / d
        cb = self.seabed_damping
        if cb is None:
            cb = 2.0 * m_n * math.sqrt(kb * d / m_n) / d
        return kb, cb

    def stable_time_steps(self) -> dict:
        """Upper bounds on MoorDyn's internal step from the line's two fastest linear modes, s.

        * ``axial``: the highest axial mode of the N-segment chain, ω_a = (2/l)·√(EA/m_l) with
          l = L/N (the chain's stiffness matrix has eigenvalues up to 4·EA/l); MoorDyn's ``BA = −ζ``
          gives that mode exactly the damping ratio ζ (c = ζ l √(E ρ_line), Line.cpp), so
          dt ≤ x(ζ)/ω_a.
        * ``seabed``: the contact mode of :attr:`seabed_contact`, dt ≤ x(ζ_c)/ω_c (only if the line
          can reach the seabed).

        x(ζ) is :func:`rk_stable_omega_dt` of the time scheme. These are linear bounds: a line
        that goes slack or is jerked can diverge a little below them (measured down to 0.78 of the
        bound), so :meth:`from_dict` accepts ``time_step ≤ STABILITY_MARGIN × bound``.

        Returns
        -------
        dict
            ``{"axial": s, "seabed": s or None}``; empty if the scheme has no known polynomial.
        """
        l_seg = self.length / self.segments
        omega_a = 2.0 / l_seg * math.sqrt(self.EA / self.mass_per_length)
        x_a = rk_stable_omega_dt(self.damping_ratio, self.time_scheme)
        if x_a is None:
            return {}
        out = {"axial": x_a / omega_a, "seabed": None}
        if self.top[2] + self.length >= self.water_depth:  # the line can reach the seabed
            kb, cb = self.seabed_contact
            m_n, d = self.mass_per_length, self.diameter
            omega_c = math.sqrt(kb * d / m_n)
            zeta_c = cb * d / (2.0 * m_n * omega_c)
            out["seabed"] = rk_stable_omega_dt(zeta_c, self.time_scheme) / omega_c
        return out

    @classmethod
    def defaults(cls) -> "UmbilicalConfig":
        """The documented default tether."""
        return cls.from_dict({})

    @classmethod
    def from_params(cls, params: VesselParameters) -> "UmbilicalConfig":
        """From ``params.extra["umbilical"]`` (the defaults if the vessel file has no such table)."""
        return cls.from_dict(params.extra.get("umbilical", {}), source=params.source, where="umbilical")

    @classmethod
    def from_dict(cls, d: Mapping, source="<dict>", where: str = "umbilical") -> "UmbilicalConfig":
        """Validate an ``[umbilical]`` table.

        Raises
        ------
        InputError
            An unknown key, both or neither-valid ``mass_per_length``/``density``, a non-positive
            length, diameter, EA, segment count or time step, a wrong vector shape.
        """
        if isinstance(d, Mapping) and "mass_per_length" in d and "density" in d:
            raise InputError("give mass_per_length or density, not both", source, where)
        v = UMBILICAL.parse(d, source, where)
        density = v.pop("density")
        if density is not None:
            v["mass_per_length"] = density * math.pi * v["diameter"] ** 2 / 4.0
        cfg = cls(**v, source=str(source))
        if cfg.top[2] < 0:
            raise InputError("the top point must not be above the surface (NED z ≥ 0)", source, f"{where}.top")
        if cfg.top[2] > cfg.water_depth:
            raise InputError("the top point is below the seabed (water_depth)", source, f"{where}.top")
        bounds = cfg.stable_time_steps()
        # the derived contact (ω_c·dt = SEABED_OMEGA_DT, ζ_c = 1) is always inside its bound: only
        # given kBot/cBot values or too long a step for the axial mode can fail here
        for mode, key in (("seabed", "seabed_damping" if cfg.seabed_damping is not None else "seabed_stiffness"),
                          ("axial", "time_step")):
            limit = bounds.get(mode)
            if limit is not None and cfg.time_step > STABILITY_MARGIN * limit:
                raise InputError(
                    f"time_step {cfg.time_step:g} s is above {STABILITY_MARGIN:g} × the {cfg.time_scheme} "
                    f"stability limit {limit:.3g} s of the line's {mode} mode (docs/umbilical.md); reduce time_step"
                    + (" or give a smaller seabed_stiffness/seabed_damping" if mode == "seabed" else " or use fewer segments"),
                    source,
                    f"{where}.{key}",
                )
        return cfg

    def to_dict(self) -> dict:
        """The ``[umbilical]`` table with every default filled in (``mass_per_length``, not ``density``)."""
        return UMBILICAL.dump(self)


def write_moordyn_input(cfg: UmbilicalConfig, path, attach_ned, fixed_bottom: bool = False) -> Path:
    """Write the MoorDyn v2 input file of the tether.

    Parameters
    ----------
    cfg : UmbilicalConfig
    path : path-like
        The file to write (MoorDyn reads companion files from its folder).
    attach_ned : array_like, shape (3,)
        Initial position of the ROV end, NED, m.
    fixed_bottom : bool
        Make the ROV end a fixed point instead of a coupled one (static checks).

    Returns
    -------
    Path
    """
    a = NED_TO_MOORDYN @ np.asarray(attach_ned, dtype=float)
    top = NED_TO_MOORDYN @ cfg.top
    bottom_type = "Fixed" if fixed_bottom else "Coupled"
    kbot, cbot = cfg.seabed_contact
    text = f"""--------------------- MoorDyn Input File ------------------------------------
rovctl umbilical (generated by rovctl.world.umbilical; frame: x north, y west, z up)
---------------------- LINE TYPES ----------------------------------------------------------
TypeName  Diam      Mass/m    EA        BA/-zeta   EI   Cd        Ca        CdAx      CaAx
(name)    (m)       (kg/m)    (N)       (N-s/-)    (-)  (-)       (-)       (-)       (-)
tether    {cfg.diameter!r}  {cfg.mass_per_length!r}  {cfg.EA!r}  {-cfg.damping_ratio!r}  0  {cfg.cd_normal!r}  {cfg.ca_normal!r}  {cfg.cd_axial!r}  {cfg.ca_axial!r}
---------------------- POINTS --------------------------------------------------------------
ID  Attachment  X         Y         Z         Mass  Volume  CdA  Ca
(#) (word)      (m)       (m)       (m)       (kg)  (m^3)   (m^2) (-)
1   Fixed       {top[0]!r}  {top[1]!r}  {top[2]!r}  0  0  0  0
2   {bottom_type}  {a[0]!r}  {a[1]!r}  {a[2]!r}  0  0  0  0
---------------------- LINES ---------------------------------------------------------------
ID  LineType  AttachA  AttachB  UnstrLen  NumSegs  LineOutputs
(#) (name)    (ID)     (ID)     (m)       (-)      (-)
1   tether    1        2        {cfg.length!r}  {cfg.segments}  -
---------------------- OPTIONS -------------------------------------------------------------
{cfg.time_step!r}  dtM
{cfg.gravity!r}  g
{cfg.water_density!r}  rho
{cfg.water_depth!r}  WtrDpth
{kbot!r}  kBot
{cbot!r}  cBot
1  WaveKin
{cfg.time_scheme}  tScheme
0  writeLog
1  disableOutput
1  disableOutTime
{cfg.ic_threshold!r}  threshIC
{cfg.ic_max_time!r}  TmaxIC
---------------------- OUTPUTS -------------------------------------------------------------
END
------------------------- need this line ---------------------------------------------------
"""
    path = Path(path)
    path.write_text(text)
    return path


@contextlib.contextmanager
def _quiet(log_path: Path):
    """Send MoorDyn's C-level console output (fd 1 and 2) to ``log_path`` for the block."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with open(log_path, "ab") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)


def attachment_kinematics(R: np.ndarray, eta, nu, r_att) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity of a body-fixed point in NED.

    p = p_CO + R r,  ṗ = R (v + ω × r)  (Fossen 2011 eq. 2.18 and the rigid-body velocity field).

    Parameters
    ----------
    R : ndarray, shape (3, 3)
        R(Θ), body → NED.
    eta, nu : array_like, shape (6,)
    r_att : array_like, shape (3,)
        The point in the body frame, m.

    Returns
    -------
    p, p_dot : ndarray, shape (3,)
        NED position (m) and velocity (m/s).
    """
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    r = np.asarray(r_att, dtype=float)
    p = eta[0:3] + R @ r
    p_dot = R @ (nu[0:3] + np.cross(nu[3:6], r))
    return p, p_dot


class MoorDynUmbilical:
    """The tether as a MoorDyn lumped-mass line, coupled to the ROV every plant step.

    Parameters
    ----------
    config : UmbilicalConfig or VesselParameters
        The tether (a parameter object is read with :meth:`UmbilicalConfig.from_params`).
    eta0 : array_like, shape (6,)
        Initial ROV pose (NED position m, Euler angles rad); the line starts in its static shape
        (MoorDyn's stationary solver) with its lower end at the attachment point, then settles in
        the current for ``config.settle_time`` s with the ROV held still.
    current : array_like, shape (3,), optional
        Initial NED current, m/s (zero if omitted).
    workdir : path-like, optional
        Folder for the generated MoorDyn input file; a fresh temporary folder (removed by
        :meth:`close`) if omitted.

    Notes
    -----
    Each :meth:`step` moves the coupled point from the attachment position at the start of the
    step with the attachment velocity (MoorDyn extrapolates the coupled point linearly over the
    step), integrates the line over ``dt`` with the internal step, and returns the line force at
    the ROV. The current is applied uniformly to every node (MoorDyn external water kinematics,
    WaveKin = 1); it is the current at the ROV, not a depth profile.
    """

    def __init__(self, config, eta0, current=None, workdir=None):
        try:
            import moordyn  # noqa: PLC0415 - optional dependency, imported where used
        except ModuleNotFoundError:  # pragma: no cover - depends on the install
            raise InputError("the MoorDyn umbilical needs the moordyn package (pip install 'rovctl[umbilical]')") from None
        self._md = moordyn
        if isinstance(config, VesselParameters):
            config = UmbilicalConfig.from_params(config)
        self.config = config
        self._own_dir = workdir is None
        self.workdir = Path(tempfile.mkdtemp(prefix="rovctl-moordyn-")) if workdir is None else Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._log = self.workdir / "moordyn_console.log"
        self.t = 0.0  # plant time, s (0 after settling)
        self._t_md = 0.0  # MoorDyn's own clock, continuous through the settling
        self._system = None
        self.tau_ext = np.zeros(6)
        self.force_ned = np.zeros(3)
        eta0 = np.asarray(eta0, dtype=float).reshape(6)
        self._current = np.zeros(3) if current is None else np.asarray(current, dtype=float).reshape(3)
        p0, _ = attachment_kinematics(self._rotation(eta0), eta0, np.zeros(6), config.attachment)
        if p0[2] < 0:
            raise InputError("the attachment point starts above the surface (NED z < 0)", config.source, "eta0")
        chord = float(np.linalg.norm(p0 - config.top))
        stretch_limit = config.length * (1.0 + 0.01)
        if chord > stretch_limit:
            raise InputError(
                f"the ROV starts {chord:.1f} m from the top point, beyond the tether length {config.length:.1f} m",
                config.source,
                "umbilical.length",
            )
        self.input_file = write_moordyn_input(config, self.workdir / "umbilical.txt", p0)
        x0 = (NED_TO_MOORDYN @ p0).tolist()
        with _quiet(self._log):
            self._system = moordyn.Create(str(self.input_file))
            err = moordyn.Init(self._system, x0, [0.0, 0.0, 0.0])
            if err == 0:
                err = moordyn.ExternalWaveKinInit(self._system)
        if err != 0:
            raise ModelError(f"MoorDyn initialisation failed with code {err} (log: {self._log})")
        self._n_kin = len(moordyn.ExternalWaveKinGetCoordinates(self._system))
        self._line = moordyn.GetLine(self._system, 1)
        self._point = moordyn.GetPoint(self._system, 2)
        self._set_current(self._current)
        self.force_ned = self._point_force_ned()
        self.tau_ext = self._body_wrench(self._rotation(eta0), self.force_ned)
        if config.settle_time > 0:
            self._settle(eta0, config.settle_time)

    # ---- helpers --------------------------------------------------------------------------
    def _rotation(self, eta) -> np.ndarray:
        return rotation(eta[3:6])

    def _set_current(self, v_c_ned) -> None:
        u = NED_TO_MOORDYN @ v_c_ned if self.config.relative_current else np.zeros(3)
        zeros = [[0.0, 0.0, 0.0]] * self._n_kin
        self._md.ExternalWaveKinSet(self._system, [u.tolist()] * self._n_kin, zeros, self._t_md)

    def _point_force_ned(self) -> np.ndarray:
        return NED_TO_MOORDYN @ np.asarray(self._md.GetPointForce(self._point), dtype=float)

    def _body_wrench(self, R, f_ned) -> np.ndarray:
        # the NED force rotated into the body frame, F_b = R(Θ)ᵀ f_n, and its moment r_att × F_b
        f_b = R.T @ f_ned
        return point_force_wrench(self.config.attachment, f_b)

    def _settle(self, eta0, duration: float) -> None:
        p0, _ = attachment_kinematics(self._rotation(eta0), eta0, np.zeros(6), self.config.attachment)
        x = (NED_TO_MOORDYN @ p0).tolist()
        chunk = 1.0
        t_end = self._t_md + duration
        while self._t_md < t_end - 1e-12:
            h = min(chunk, t_end - self._t_md)
            try:
                self._md.Step(self._system, x, [0.0, 0.0, 0.0], self._t_md, h)
            except Exception as exc:  # noqa: BLE001 - cmoordyn raises plain exceptions on NaN states
                raise ModelError(f"MoorDyn failed while settling ({exc}); reduce umbilical.time_step") from exc
            self._t_md += h
        self._set_current(self._current)
        self.force_ned = self._point_force_ned()
        self.tau_ext = self._body_wrench(self._rotation(eta0), self.force_ned)

    # ---- the stepping verb ---------------------------------------------------------------
    def step(self, dt: float, eta, nu, current=None) -> np.ndarray:
        """Advance the line by ``dt`` with the ROV at (η, ν) and return τ_ext.

        Parameters
        ----------
        dt : float
            Plant step, s (a multiple of the internal step is not required; MoorDyn shortens its
            last internal step).
        eta, nu : array_like, shape (6,)
            ROV state at the start of the step.
        current : array_like, shape (3,), optional
            NED current over the step, m/s; the previous one if omitted.

        Returns
        -------
        tau_ext : ndarray, shape (6,)
            Force (N, body frame) and moment about CO (N·m) of the tether on the ROV.
        """
        if self._system is None:
            raise ModelError("the MoorDyn umbilical is closed")
        eta = np.asarray(eta, dtype=float).reshape(6)
        nu = np.asarray(nu, dtype=float).reshape(6)
        if current is not None:
            c = np.asarray(current, dtype=float).reshape(3)
            if not np.array_equal(c, self._current):
                self._current = c
                self._set_current(c)
        R = self._rotation(eta)
        p, p_dot = attachment_kinematics(R, eta, nu, self.config.attachment)
        advice = (
            f"reduce umbilical.time_step (now {self.config.time_step:g} s; the explicit integrator's limit "
            f"shrinks with the segment length, docs/umbilical.md)"
        )
        try:
            f = self._md.Step(
                self._system, (NED_TO_MOORDYN @ p).tolist(), (NED_TO_MOORDYN @ p_dot).tolist(), self._t_md, float(dt)
            )
        except Exception as exc:  # noqa: BLE001 - cmoordyn raises plain exceptions on NaN states
            raise ModelError(f"MoorDyn failed at t = {self.t:.3f} s ({exc}); {advice}") from exc
        self.t += float(dt)
        self._t_md += float(dt)
        f_ned = NED_TO_MOORDYN @ np.asarray(f, dtype=float)
        if not np.all(np.isfinite(f_ned)):
            raise ModelError(f"MoorDyn returned a non-finite force at t = {self.t:.3f} s; {advice}")
        self.force_ned = f_ned
        self.tau_ext = self._body_wrench(R, f_ned)
        return self.tau_ext.copy()

    # ---- read-outs --------------------------------------------------------------------------
    @property
    def tension_rov(self) -> float:
        """Tension magnitude at the ROV end, N."""
        return float(np.linalg.norm(self.force_ned))

    @property
    def force_top_ned(self) -> np.ndarray:
        """Force of the line on the ship (top point), NED, N, shape (3,).

        MoorDyn computes no force on a fixed point; it is the net force on the line's end node 0
        (the end segment's tension plus the node's half-segment wet weight and drag).
        """
        return NED_TO_MOORDYN @ np.asarray(self._md.GetLineNodeForce(self._line, 0), dtype=float)

    @property
    def tension_top(self) -> float:
        """Tension magnitude at the ship end, N."""
        return float(np.linalg.norm(self.force_top_ned))

    def node_positions(self) -> np.ndarray:
        """Node positions, NED, m, shape (segments + 1, 3), from the top end."""
        n = self.config.segments
        pts = np.array([self._md.GetLineNodePos(self._line, i) for i in range(n + 1)])
        return pts @ NED_TO_MOORDYN.T

    def close(self) -> None:
        """Free MoorDyn and remove the temporary folder."""
        if self._system is not None:
            self._md.Close(self._system)  # silent, unlike Create/Init
            self._system = None
        if self._own_dir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        with contextlib.suppress(Exception):
            self.close()


class SpringUmbilical:
    """The thesis cable model as an external force: τ_ext = −K_cd (η − η_cd).

    Thesis (2.2) has K_cd(η − η_cd) on the left-hand side, so on the right it is −K_cd(η − η_cd);
    with the thesis's K_cd = diag(−10, −10, −10, 0, 0, 0) it pushes the ROV *away* from η_cd
    (an anti-spring, minerva-notes.md).

    Parameters
    ----------
    params : VesselParameters
        K_cd and η_cd.
    rotated : bool
        False (default): the thesis form literally, an NED offset used as a body-frame force.
        True: the translational part rotated into the body frame, R(Θ)ᵀ K_p (p − p_cd), as the
        extended model's ``rotated_mooring`` option.
    """

    def __init__(self, params: VesselParameters, rotated: bool = False):
        self.K_cd = np.array(params.K_cd, dtype=float)
        self.eta_cd = np.array(params.eta_cd, dtype=float)
        self.rotated = bool(rotated)
        self.tau_ext = np.zeros(6)

    def force(self, eta) -> np.ndarray:
        """τ_ext (6,) at pose η (no state)."""
        eta = np.asarray(eta, dtype=float).reshape(6)
        f = -self.K_cd * (eta - self.eta_cd)
        if self.rotated:
            R = rotation(eta[3:6])
            f = np.concatenate([R.T @ f[0:3], f[3:6]])
        return f

    def step(self, dt: float, eta, nu, current=None) -> np.ndarray:
        """Same interface as :meth:`MoorDynUmbilical.step`; the spring has no dynamics."""
        self.tau_ext = self.force(eta)
        return self.tau_ext.copy()


# --------------------------------------------------------------------------------------------
# comparison on a scripted trajectory


def scripted_trajectory(waypoints, speed: float, dt: float, hold: float = 20.0, accel: float = 0.05, yaw_rate: float = 0.1):
    """A kinematic ROV trajectory through waypoints: turn on the spot, then a straight leg.

    At each waypoint the ROV stops, turns to the next leg's heading at ``yaw_rate``, then runs the
    leg with a trapezoidal speed profile (acceleration ``accel`` up to ``speed`` and down to rest),
    so position, velocity and heading are continuous — MoorDyn's coupled point sees no velocity
    jumps. Roll and pitch are zero.

    Parameters
    ----------
    waypoints : array_like, shape (n, 3)
        NED positions, m; the trajectory starts at the first.
    speed : float
        Cruise speed along each leg, m/s.
    dt : float
        Sample time, s.
    hold : float
        Seconds held still at the start before the first turn.
    accel : float
        Acceleration and deceleration along a leg, m/s².
    yaw_rate : float
        Turn rate at the waypoints, rad/s.

    Returns
    -------
    t : ndarray, shape (N,)
    eta, nu : ndarray, shape (N, 6)
        Pose (m, rad) and body velocity (m/s, rad/s).
    """
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 3 or len(wp) < 2:
        raise InputError("waypoints must be an (n ≥ 2, 3) array")
    if min(speed, dt, accel, yaw_rate) <= 0 or hold < 0:
        raise InputError("speed, dt, accel and yaw_rate must be positive, hold not negative")
    segments = []  # (duration, function τ ↦ (eta, nu)) pieces of the trajectory
    d0 = wp[1] - wp[0]
    psi = math.atan2(d0[1], d0[0])

    def still(p, yaw):
        return lambda tau: ([*p, 0.0, 0.0, yaw], [0.0] * 6)

    segments.append((hold, still(wp[0], psi)))
    for a, b in zip(wp[:-1], wp[1:]):
        d = b - a
        L = float(np.linalg.norm(d))
        if L == 0:
            continue
        e = d / L
        new_psi = math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 1e-9 else psi
        dpsi = math.atan2(math.sin(new_psi - psi), math.cos(new_psi - psi))
        if abs(dpsi) > 0:
            T_turn = abs(dpsi) / yaw_rate
            r = math.copysign(yaw_rate, dpsi)
            segments.append((T_turn, (lambda p0, y0, r: lambda tau: ([*p0, 0.0, 0.0, y0 + r * tau], [0, 0, 0, 0, 0, r]))(a, psi, r)))
        psi = new_psi
        v_max = min(speed, math.sqrt(accel * L))  # triangular profile on short legs
        t_a = v_max / accel
        t_c = (L - v_max * t_a) / v_max
        T = 2 * t_a + t_c

        def leg(tau, a=a, e=e, L=L, v_max=v_max, t_a=t_a, t_c=t_c, T=T, yaw=psi):
            if tau < t_a:
                s_, v_ = 0.5 * accel * tau**2, accel * tau
            elif tau < t_a + t_c:
                s_, v_ = 0.5 * v_max * t_a + v_max * (tau - t_a), v_max
            else:
                rem = max(0.0, T - tau)
                s_, v_ = L - 0.5 * accel * rem**2, accel * rem
            v_n = e * v_
            # body velocity with zero roll and pitch: the NED velocity rotated by −ψ
            u = v_n[0] * math.cos(yaw) + v_n[1] * math.sin(yaw)
            v = -v_n[0] * math.sin(yaw) + v_n[1] * math.cos(yaw)
            return [*(a + e * s_), 0.0, 0.0, yaw], [u, v, v_n[2], 0.0, 0.0, 0.0]

        segments.append((T, leg))
    total = sum(T for T, _ in segments)
    t = np.arange(0.0, total + 0.5 * dt, dt)
    eta = np.zeros((len(t), 6))
    nu = np.zeros((len(t), 6))
    starts = np.cumsum([0.0] + [T for T, _ in segments])
    j = 0
    for k, tk in enumerate(t):
        while j < len(segments) - 1 and tk >= starts[j + 1]:
            j += 1
        e_k, n_k = segments[j][1](min(tk - starts[j], segments[j][0]))
        eta[k], nu[k] = e_k, n_k
    return t, eta, nu


def compare_forces(params: VesselParameters, t, eta, nu, current=None, config: UmbilicalConfig | None = None):
    """Forces of the MoorDyn tether and the thesis spring along a trajectory.

    Parameters
    ----------
    params : VesselParameters
        K_cd, η_cd and the ``[umbilical]`` table.
    t : ndarray, shape (N,)
        Sample times, s (uniform or not).
    eta, nu : ndarray, shape (N, 6)
    current : array_like, shape (3,), optional
        Constant NED current, m/s.
    config : UmbilicalConfig, optional
        Overrides the vessel file's tether.

    Returns
    -------
    dict
        ``t`` (N,), ``moordyn`` (N, 6) and ``spring`` (N, 6) body-frame τ_ext, ``spring_rotated``
        (N, 6), ``moordyn_ned`` (N, 3) the tether force in NED.
    """
    cfg = UmbilicalConfig.from_params(params) if config is None else config
    spring = SpringUmbilical(params)
    spring_rot = SpringUmbilical(params, rotated=True)
    out_md = np.zeros((len(t), 6))
    out_md_ned = np.zeros((len(t), 3))
    out_sp = np.zeros((len(t), 6))
    out_sr = np.zeros((len(t), 6))
    with MoorDynUmbilical(cfg, eta[0], current=current) as md:
        out_md[0] = md.tau_ext
        out_md_ned[0] = md.force_ned
        for k in range(len(t)):
            if k > 0:
                out_md[k] = md.step(t[k] - t[k - 1], eta[k - 1], nu[k - 1])
                out_md_ned[k] = md.force_ned
            out_sp[k] = spring.force(eta[k])
            out_sr[k] = spring_rot.force(eta[k])
    return {"t": np.asarray(t), "moordyn": out_md, "moordyn_ned": out_md_ned, "spring": out_sp, "spring_rotated": out_sr}


def plot_force_comparison(result: Mapping, out_png, title: str = "") -> Path:
    """Plot :func:`compare_forces` output (body-frame X, Y, Z and |F|) to a PNG, atomically."""
    import matplotlib  # noqa: PLC0415 - plotting only

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    from ..io import atomic_write  # noqa: PLC0415

    t = result["t"]
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    labels = ("X (surge), N", "Y (sway), N", "Z (heave), N")
    for i, ax in enumerate(axes[:3]):
        ax.plot(t, result["moordyn"][:, i], label="MoorDyn tether")
        ax.plot(t, result["spring"][:, i], "--", label="thesis spring −K_cd(η−η_cd)")
        ax.plot(t, result["spring_rotated"][:, i], ":", label="spring, Rᵀ-rotated")
        ax.set_ylabel(labels[i])
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[3].plot(t, np.linalg.norm(result["moordyn"][:, :3], axis=1), label="MoorDyn |F|")
    axes[3].plot(t, np.linalg.norm(result["spring"][:, :3], axis=1), "--", label="spring |F|")
    axes[3].set_ylabel("|F|, N")
    axes[3].set_xlabel("time, s")
    axes[3].grid(True, alpha=0.3)
    axes[3].legend(fontsize=8, loc="best")
    fig.suptitle(title or "Umbilical force on the ROV, body frame")
    fig.tight_layout()
    out_png = Path(out_png)
    with atomic_write(out_png, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return out_png
