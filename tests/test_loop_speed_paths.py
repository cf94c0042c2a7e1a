"""The compiled loop's shortcuts give the numbers of the paths they replace (issue 13, item 7).

Each shortcut is checked against the second method it stands for, bit for bit: the indexed seabed cell
against CasADi's interpolant, M(θ)⁻¹ given once per run against M(θ)⁻¹ in every period, the sonar's
block of draws against one call per draw, the standing current against stepping it.
"""

import casadi as ca
import numpy as np

from rovctl.vessel.model import VesselModel
from rovctl.vessel.params import load_vessel
from rovctl.vessel.plant import Plant, plant_step_function
from rovctl.world.environment import Current
from rovctl.world.seabed import Seabed, seabed_depth_function
from rovctl.world.sonar import SonarArray

from conftest import MINERVA


def test_indexed_seabed_cell_equals_the_interpolant_lookup():
    # a grid off the origin, 0.7 m cells; points inside, on cell edges and off the map (clamped to a border cell)
    sb = Seabed.synthetic((-7.0, 23.0), (3.0, 19.0), 0.7, 25.0, 15.0, seed=5)
    mx, sx = seabed_depth_function(sb.grid), seabed_depth_function(sb.grid, sym=ca.SX)  # index / interpolant
    rng = np.random.default_rng(3)
    pts = np.vstack([np.column_stack([rng.uniform(-9.0, 25.0, 300), rng.uniform(1.0, 21.0, 300)]),
                     [[-7.0, 3.0], [23.0, 19.0], [0.0, 10.5], [-50.0, 50.0]]])
    values = sb.values_input()
    f_mx, f_sx = mx.map(len(pts)), sx.map(len(pts))
    a = [np.array(o) for o in f_mx(pts.T, values)]
    b = [np.array(o) for o in f_sx(pts.T, values)]
    for x, y in zip(a, b):  # the same cell coefficients, so the same operations on them: equal, not close
        np.testing.assert_array_equal(x, y)
    # and both are the seabed's own bilinear depth where the point is on the map
    on = a[2].ravel() > 0.5
    np.testing.assert_allclose(a[0].ravel()[on], sb.depth(pts[on, 0], pts[on, 1]), rtol=0, atol=1e-12)


def test_plant_period_with_mass_inverse_given_equals_the_period_that_computes_it():
    p = load_vessel(MINERVA)
    model = VesselModel(p, "extended")
    rng = np.random.default_rng(1)
    theta = model.theta_nominal * (1.0 + rng.uniform(-0.4, 0.4, model.n_theta))
    plant = Plant(model, theta, np.zeros(12), 0.01, 0.05, native=False)
    full = plant_step_function(model, 0.05, 5, "p")  # M(θ)⁻¹ inside, as before the shortcut
    for _ in range(5):
        x = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.5, 0.5, 6)])
        tau, cur, ext = rng.uniform(-200, 200, 6), rng.uniform(-0.3, 0.3, 3), rng.uniform(-20, 20, 6)
        a = np.array(full(x, tau, theta, cur, ext)).ravel()
        b = np.array(plant.period_function(x, tau, theta, cur, ext, plant.mass_inverse)).ravel()
        np.testing.assert_array_equal(a, b)  # the same operations in the same order
    np.testing.assert_allclose(plant.mass_inverse @ np.array(model.mass_matrix(ca.DM(theta))), np.eye(6),
                               atol=1e-12)


def test_sonar_block_of_draws_equals_one_call_per_draw():
    p = load_vessel(MINERVA)
    arr = SonarArray(p.sonars, 0.05, 0.1, np.random.default_rng(9), outlier_probability=0.2)
    noise, dropout, spurious = arr.draw(40)
    rng, n = np.random.default_rng(9), arr.n  # the documented order: n normals, then 3 × n uniforms, per ping
    for i in range(40):
        z, u = rng.standard_normal(n), rng.random((3, n))
        np.testing.assert_array_equal(noise[i], 0.05 * z)
        np.testing.assert_array_equal(dropout[i], (u[0] < 0.1).astype(float))
        np.testing.assert_array_equal(spurious[i], np.where(u[1] < 0.2, u[2], 1.0))
    assert arr.rng.random() == rng.random()  # the generator is left where the calls leave it


def test_standing_current_equals_stepping_it():
    cfg = {"speed": 0.2, "direction_deg": 90.0}  # σ = 0: the process sits at its mean
    fast, slow = Current(cfg, 4), Current(cfg, 4)
    slow._standing = lambda dt: None  # the general path: the step Function mapaccum'd over the drawn noise
    a = np.hstack([fast.steps(0.05, 700) for _ in range(7)])
    b = np.hstack([slow.steps(0.05, 700) for _ in range(7)])
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fast.state, slow.state)
    assert fast.t == slow.t and fast.rng.random() == slow.rng.random()
    # a current that moves (σ > 0) is never taken as standing
    moving = Current({"speed": 0.2, "direction_deg": 90.0, "speed_std": 0.05}, 4)
    assert moving._standing(0.05) is None
