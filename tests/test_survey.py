"""Survey geometry: lawn-mower lines from the camera's swath, and the coverage raster."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rovctl.errors import InputError
from rovctl.vessel.params import Camera, load_vessel
from rovctl.world.seabed import Seabed
from rovctl.vessel.model import rotation
from rovctl.mission.survey import CoverageRaster, SurveyConfig, lawnmower_lines, line_spacing, swath_width

MINERVA = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"


def _fly(raster, lines, camera, altitude, step=0.1):
    """Level flight along each line at constant altitude above a flat seabed, footprint every ``step`` m."""
    for line in lines:
        n = int(math.ceil(line.length / step)) + 1
        for f in np.linspace(0.0, 1.0, n):
            x, y = line.start + f * (line.end - line.start)
            raster.update(np.array([x, y, 10.0, 0.0, 0.0, line.heading]), altitude, camera)


def test_line_spacing_and_layout_by_hand():
    # altitude 2 m, 60° across: swath = 2·2·tan 30° = 4 × 0.5773502692 = 2.309401077 m;
    # 20 % overlap: spacing = 0.8 × 2.309401077 = 1.847520861 m
    assert swath_width(2.0, math.radians(60.0)) == pytest.approx(2.309401077, abs=1e-9)
    assert line_spacing(2.0, math.radians(60.0), 0.2) == pytest.approx(1.847520861, abs=1e-9)
    lines = lawnmower_lines((5.0, -3.0), (30.0, 20.0), math.radians(30.0), 2.0, math.radians(60.0), 0.2, run_in=1.5)
    # n = ceil((20 − 2.309401077)/1.847520861) + 1 = ceil(9.5753) + 1 = 11 lines;
    # centred: b0 = (20 − 10 × 1.847520861)/2 = 0.762395695 m from the corner edge
    assert len(lines) == 11
    ca, sa = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    along, across = np.array([ca, sa]), np.array([-sa, ca])
    for k, line in enumerate(lines):
        rel_s = line.start - np.array([5.0, -3.0])
        rel_e = line.end - np.array([5.0, -3.0])
        b = 0.762395695 + k * 1.847520861
        assert rel_s @ across == pytest.approx(b, abs=1e-8) and rel_e @ across == pytest.approx(b, abs=1e-8)
        a_s, a_e = rel_s @ along, rel_e @ along
        # alternating: even lines run −1.5 → 31.5 m along 30°, odd lines back along 210° (−150°)
        if k % 2 == 0:
            assert (a_s, a_e) == pytest.approx((-1.5, 31.5), abs=1e-9)
            assert line.heading == pytest.approx(math.radians(30.0), abs=1e-12)
        else:
            assert (a_s, a_e) == pytest.approx((31.5, -1.5), abs=1e-9)
            assert line.heading == pytest.approx(math.radians(-150.0), abs=1e-12)
        # the stated heading is the course from start to end
        d = line.end - line.start
        assert math.atan2(d[1], d[0]) == pytest.approx(line.heading, abs=1e-12)
    # the swaths [b − w/2, b + w/2] cover [0, 20] with the requested overlap between neighbours
    assert 0.762395695 - 2.309401077 / 2 <= 0.0
    assert 0.762395695 + 10 * 1.847520861 + 2.309401077 / 2 >= 20.0


def test_single_line_when_the_swath_is_wider_than_the_rectangle():
    lines = lawnmower_lines((0.0, 0.0), (10.0, 1.0), 0.0, 2.0, math.radians(60.0), 0.3)
    assert len(lines) == 1
    np.testing.assert_allclose(lines[0].start, [0.0, 0.5])  # down the middle
    np.testing.assert_allclose(lines[0].end, [10.0, 0.5])


@pytest.mark.parametrize("kw, key", [({"side_overlap": 1.0}, "side_overlap"), ({"altitude": 0.0}, "altitude")])
def test_lawnmower_rejects_bad_input(kw, key):
    args = dict(corner=(0, 0), size=(10, 10), heading=0.0, altitude=2.0, fov_across=1.0, side_overlap=0.2)
    args.update(kw)
    with pytest.raises(InputError) as exc:
        lawnmower_lines(**args)
    assert exc.value.key == key


def test_lawnmower_survey_covers_the_whole_rectangle():
    camera = load_vessel(MINERVA).camera
    cfg = SurveyConfig.from_dict(
        {"corner": [10.0, 20.0], "size": [24.0, 14.0], "heading_deg": 35.0, "altitude": 2.0,
         "side_overlap": 0.2, "speed": 0.3, "run_in": 0.0, "coverage_resolution": 0.1},
        "survey.toml",
    )
    lines = cfg.lines(camera)
    raster = cfg.coverage_raster()
    _fly(raster, lines, camera, cfg.altitude)
    # the camera hangs 0.4 m below the origin: lines are planned for its 1.6 m height, so in level
    # flight adjacent footprints overlap by 20 % and every cell centre is imaged; the ends are
    # covered by the along-track half footprint (1.6 tan 23° = 0.68 m > the 0.3 m camera offset)
    assert raster.fraction() == 1.0
    # and the plan is the hand formula at the camera height: spacing 0.8 × 2 × 1.6 × tan 30°
    across = np.array([-math.sin(cfg.heading), math.cos(cfg.heading)])
    offsets = sorted((line.start - np.array([10.0, 20.0])) @ across for line in lines)
    np.testing.assert_allclose(np.diff(offsets), 0.8 * 2 * 1.6 * math.tan(math.radians(30.0)), atol=1e-9)


def test_coverage_of_a_straight_path_equals_the_swept_area():
    camera = load_vessel(MINERVA).camera  # position (0.3, 0, 0.4), 60° across, 46° along
    L, W, res, heading = 30.0, 10.0, 0.1, math.radians(30.0)
    corner = np.array([5.0, -3.0])
    raster = CoverageRaster(corner, (L, W), heading, res)
    along, across = np.array([math.cos(heading), math.sin(heading)]), np.array([-math.sin(heading), math.cos(heading)])
    b_line, a0, a1, altitude = 4.0, 5.0, 20.0, 2.0
    for a in np.arange(a0, a1 + 1e-9, 0.05):
        x, y = corner + a * along + b_line * across
        raster.update(np.array([x, y, 10.0, 0.0, 0.0, heading]), altitude, camera)
    h = altitude - 0.4  # camera height above the seabed
    half_across = h * math.tan(math.radians(30.0))
    half_along = h * math.tan(math.radians(23.0))
    # analytic: the union of the footprints is the rectangle swept by the footprint, shifted 0.3 m
    # forward by the camera offset
    len_a = (a1 + 0.3 + half_along) - (a0 + 0.3 - half_along)
    len_b = 2 * half_across
    expected = len_a * len_b / (L * W)
    # the count of cell centres in an interval is within one cell of length/res per axis:
    # one cell row along and one across
    tol = (len_a * res + len_b * res + res * res) / (L * W)
    assert raster.fraction() == pytest.approx(expected, abs=tol)

    # sharper, by counting: the cells whose centre (i + ½)·res lies in the swept intervals
    def n_centres(lo, hi):
        return math.floor(hi / res - 0.5) - math.ceil(lo / res - 0.5) + 1

    n_along = n_centres(a0 + 0.3 - half_along, a1 + 0.3 + half_along)
    n_cells = n_along * n_centres(b_line - half_across, b_line + half_across)
    assert np.count_nonzero(raster.grid) == n_cells


@pytest.mark.parametrize("Theta", [(0.25, 0.0, 0.0), (0.0, -0.2, 0.0), (0.15, 0.1, 1.1)])
def test_tilted_camera_footprint_matches_ray_cast_and_its_area(Theta):
    camera = Camera(np.array([0.2, -0.1, 0.3]), math.radians(60.0), math.radians(46.0))
    eta = np.array([20.0, 20.0, 10.0, *Theta])
    altitude, res = 3.0, 0.02
    raster = CoverageRaster((10.0, 10.0), (20.0, 20.0), 0.0, res)
    corners = raster.footprint(eta, altitude, camera)
    # second method: cast the four corner rays against a flat Seabed at z + altitude
    R = rotation(Theta)
    ta, tb = math.tan(camera.fov_along / 2), math.tan(camera.fov_across / 2)
    body = np.array([[ta, tb, 1], [ta, -tb, 1], [-ta, -tb, 1], [-ta, tb, 1]], dtype=float)
    d = body @ R.T
    o = np.tile(eta[:3] + R @ camera.position, (4, 1))
    flat = Seabed.tilted_plane((0, 40), (0, 40), 1.0, 13.0)
    r = flat.ray_cast(o, d / np.linalg.norm(d, axis=1, keepdims=True), 100.0)
    hits = o + r[:, None] * d / np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(corners, hits[:, :2], rtol=0, atol=1e-9)
    if Theta[1] == 0.0 and Theta[2] == 0.0:
        # pure roll: analytic trapezoid, Y± = h tan(±β − φ), half-length h tan α cos β / cos(±β − φ)
        # h is the camera's own height above the plane: the roll turns its offset too
        phi, beta, alpha = Theta[0], camera.fov_across / 2, camera.fov_along / 2
        h = altitude - (R @ camera.position)[2]
        Yp, Ym = h * math.tan(beta - phi), h * math.tan(-beta - phi)
        Xp = h * math.tan(alpha) * math.cos(beta) / math.cos(beta - phi)
        Xm = h * math.tan(alpha) * math.cos(beta) / math.cos(-beta - phi)
        analytic = (Yp - Ym) * (Xp + Xm)
    else:
        x, y = corners[:, 0], corners[:, 1]
        analytic = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))  # shoelace
    raster.update(eta, altitude, camera)
    area = np.count_nonzero(raster.grid) * res * res
    perimeter = np.sum(np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1))
    # cells misclassified only along the boundary: at most one cell per res of perimeter
    assert area == pytest.approx(analytic, abs=perimeter * res)


def test_footprint_on_a_sloping_seabed_plane():
    camera = Camera(np.zeros(3), math.radians(60.0), math.radians(46.0))
    g = (0.2, -0.1)
    eta = np.array([20.0, 20.0, 10.0, 0.05, -0.1, 0.4])
    raster = CoverageRaster((10.0, 10.0), (20.0, 20.0), 0.0, 0.05)
    altitude = 2.5
    corners = raster.footprint(eta, altitude, camera, seabed_gradient=g)
    plane = Seabed.tilted_plane((0, 40), (0, 40), 1.0, 12.5, g, (20.0, 20.0))
    R = rotation(eta[3:])
    ta, tb = math.tan(camera.fov_along / 2), math.tan(camera.fov_across / 2)
    d = np.array([[ta, tb, 1], [ta, -tb, 1], [-ta, -tb, 1], [-ta, tb, 1]], dtype=float) @ R.T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.tile(eta[:3], (4, 1))
    hits = o + plane.ray_cast(o, d, 100.0)[:, None] * d
    np.testing.assert_allclose(corners, hits[:, :2], rtol=0, atol=1e-9)  # exact ray-plane on both sides


def test_footprint_is_skipped_when_a_corner_ray_misses_the_seabed():
    camera = Camera(np.zeros(3), math.radians(60.0), math.radians(46.0))
    raster = CoverageRaster((0.0, 0.0), (10.0, 10.0), 0.0, 0.1)
    # rolled 70°: the starboard edge of a 60° field of view looks above the horizon
    assert raster.update(np.array([5.0, 5.0, 0.0, math.radians(70.0), 0.0, 0.0]), 2.0, camera) == 0
    assert raster.n_skipped == 1 and raster.fraction() == 0.0


def test_cross_track_sign_is_positive_to_starboard():
    line = lawnmower_lines((0.0, 0.0), (10.0, 1.0), math.radians(90.0), 2.0, math.radians(60.0), 0.2)[0]
    # heading east: starboard is south (−x)
    assert line.cross_track(line.start[0] - 0.7, line.start[1] + 3.0) == pytest.approx(0.7, abs=1e-12)
    assert line.along_track(line.start[0] - 0.7, line.start[1] + 3.0) == pytest.approx(3.0, abs=1e-12)


def test_survey_config_validation_and_round_trip():
    table = {"corner": [0, 0], "size": [50, 30], "heading_deg": 90, "altitude": 2.0, "side_overlap": 0.2, "speed": 0.3}
    cfg = SurveyConfig.from_dict(table, "s.toml")
    assert cfg.heading == pytest.approx(math.pi / 2) and cfg.run_in == 2.0
    assert SurveyConfig.from_dict(cfg.to_dict(), "s.toml") == cfg
    for bad, key in [({"altitdue": 2}, "survey.altitdue"), ({"side_overlap": 1.0}, "survey.side_overlap"),
                     ({"size": [50, -1]}, "survey.size"), ({"speed": "fast"}, "survey.speed")]:
        with pytest.raises(InputError) as exc:
            SurveyConfig.from_dict({**table, **bad}, "s.toml")
        assert exc.value.key == key and exc.value.source == "s.toml"
    with pytest.raises(InputError) as exc:
        SurveyConfig.from_dict({k: v for k, v in table.items() if k != "speed"}, "s.toml")
    assert exc.value.key == "survey.speed"
    with pytest.raises(InputError, match="fov_across_deg"):
        cfg.lines(None)


@settings(max_examples=200, deadline=None)
@given(
    width=st.floats(0.5, 200.0),
    altitude=st.floats(0.5, 10.0),
    fov_deg=st.floats(10.0, 120.0),
    overlap=st.floats(0.0, 0.9),
)
def test_lawnmower_swaths_always_cover_the_width_with_the_requested_overlap(width, altitude, fov_deg, overlap):
    lines = lawnmower_lines((0.0, 0.0), (10.0, width), 0.0, altitude, math.radians(fov_deg), overlap)
    swath = 2 * altitude * math.tan(math.radians(fov_deg) / 2)
    b = np.array([line.start[1] for line in lines])  # heading north: across-track offset is east
    # the union of [b − w/2, b + w/2] covers [0, width] (1e-9 m rounding), neighbours exactly
    # swath·(1 − overlap) apart, and no more lines than needed (dropping one would leave a gap)
    assert b[0] - swath / 2 <= 1e-9 and b[-1] + swath / 2 >= width - 1e-9
    if len(lines) > 1:
        # positions up to 200 m carry ~1e-13 m of rounding, so differences are compared absolutely
        np.testing.assert_allclose(np.diff(b), swath * (1 - overlap), rtol=0, atol=1e-12)
        assert (len(lines) - 2) * swath * (1 - overlap) + swath < width
    assert all(line.heading == (0.0 if k % 2 == 0 else math.pi) for k, line in enumerate(lines))


def test_cell_centres_map_back_to_the_rectangle_frame():
    heading = math.radians(-40.0)
    raster = CoverageRaster((3.0, 4.0), (6.0, 2.0), heading, 0.5)
    x, y, imaged = raster.cell_centres()
    assert x.shape == raster.shape == (12, 4) and not imaged.any()
    # cell (i, j) centre: corner + (i + ½)·0.5·e_along + (j + ½)·0.5·e_across
    along = np.array([math.cos(heading), math.sin(heading)])
    across = np.array([-math.sin(heading), math.cos(heading)])
    p = np.array([3.0, 4.0]) + 5.75 * along + 1.75 * across  # cell (11, 3)
    assert (x[11, 3], y[11, 3]) == pytest.approx(tuple(p), abs=1e-12)
    np.testing.assert_allclose(raster.outline()[2], np.array([3.0, 4.0]) + 6.0 * along + 2.0 * across, atol=1e-12)


def test_frames_above_the_visibility_height_are_not_counted():
    camera = Camera(np.zeros(3), math.radians(60.0), math.radians(46.0))
    raster = CoverageRaster((0.0, 0.0), (10.0, 10.0), 0.0, 0.1, max_height=4.0)
    eta = np.array([5.0, 5.0, 0.0, 0.0, 0.0, 0.0])
    assert raster.update(eta, 4.5, camera) == 0 and raster.n_skipped == 1
    # at 4 m the 60° × 46° footprint is 4.62 m × 3.40 m = 15.7 m² ≈ 1571 cells of 0.01 m²
    # (± one cell per 0.1 m of its 16 m perimeter)
    area = 4 * 4.0**2 * math.tan(math.radians(30)) * math.tan(math.radians(23))
    assert abs(raster.update(eta, 4.0, camera) - area / 0.01) <= 160


# ------------------------------------------------------------------ batched coverage updates
def _reference_update(raster, eta, altitude, camera, g, R):
    """The single-footprint law in plain floats, as it stood before the vectorised core (a frozen
    second implementation: the batched raster must mark exactly the cells this marks)."""
    raster.n_updates += 1
    x, y, z = (float(v) for v in eta[:3])
    R = np.asarray(R, float).tolist()
    ta, tb = math.tan(camera.fov_along / 2.0), math.tan(camera.fov_across / 2.0)
    cx, cy, cz = (float(v) for v in camera.position)
    ox = x + R[0][0] * cx + R[0][1] * cy + R[0][2] * cz
    oy = y + R[1][0] * cx + R[1][1] * cy + R[1][2] * cz
    oz = z + R[2][0] * cx + R[2][1] * cy + R[2][2] * cz
    gx, gy = (float(v) for v in g)
    height = z + altitude + gx * (ox - x) + gy * (oy - y) - oz
    corners = []
    if 0 < height <= raster.max_height:
        for sa, sb in ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)):
            bx, by = sa * ta, sb * tb
            rx = R[0][0] * bx + R[0][1] * by + R[0][2]
            ry = R[1][0] * bx + R[1][1] * by + R[1][2]
            rz = R[2][0] * bx + R[2][1] * by + R[2][2]
            denom = rz - gx * rx - gy * ry
            if denom <= 1e-9:
                break
            corners.append((ox + height / denom * rx, oy + height / denom * ry))
    if len(corners) < 4:
        raster.n_skipped += 1
        return 0
    (c, s), (x0, y0) = raster._to_local[0].tolist(), raster.corner.tolist()
    pts = [((px - x0) * c + (py - y0) * s, -(px - x0) * s + (py - y0) * c) for px, py in corners]
    (ra, rb), (na, nb) = raster.res, raster.shape
    i0 = max(0, math.ceil(min(p[0] for p in pts) / ra - 0.5))
    i1 = min(na - 1, math.floor(max(p[0] for p in pts) / ra - 0.5))
    area2 = sum(pts[k][0] * pts[(k + 1) % 4][1] - pts[(k + 1) % 4][0] * pts[k][1] for k in range(4))
    sign = 1.0 if area2 > 0 else -1.0
    new = 0
    for i in range(i0, i1 + 1):
        a = (i + 0.5) * ra
        lo, hi = -math.inf, math.inf
        for k in range(4):
            (ak, bk), (a1, b1) = pts[k], pts[(k + 1) % 4]
            ea, eb = a1 - ak, b1 - bk
            if sign * ea > 0:
                lo = max(lo, bk + eb * (a - ak) / ea)
            elif sign * ea < 0:
                hi = min(hi, bk + eb * (a - ak) / ea)
            elif -sign * eb * (a - ak) < 0:
                lo, hi = math.inf, -math.inf
        if not hi >= lo:
            continue
        j0, j1 = max(0, math.ceil(lo / rb - 0.5)), min(nb - 1, math.floor(hi / rb - 0.5))
        if j1 >= j0:
            row = raster.grid[i, j0 : j1 + 1]
            new += (j1 - j0 + 1) - int(np.count_nonzero(row))
            row[:] = True
    return new


def _three_ways(make, etas, alts, camera, grads, R):
    """The same footprints through update_many, sequential update and the frozen reference."""
    rasters, news = [make() for _ in range(3)], []
    news.append(rasters[0].update_many(etas, alts, camera, grads, R=R))
    news.append(sum(rasters[1].update(e, h, camera, g, R=r) for e, h, g, r in zip(etas, alts, grads, R)))
    news.append(sum(_reference_update(rasters[2], e, h, camera, g, r) for e, h, g, r in zip(etas, alts, grads, R)))
    return rasters, news


def _assert_same(rasters, news):
    ref = rasters[-1]
    for r in rasters[:-1]:
        assert np.array_equal(r.grid, ref.grid)
        assert (r.n_updates, r.n_skipped) == (ref.n_updates, ref.n_skipped)
    assert news[0] == news[1] == news[2] == np.count_nonzero(ref.grid)


def test_update_many_marks_the_same_cells_as_sequential_updates_on_the_default_survey():
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import run
    from rovctl.vessel.model import rotations

    # the first 100 s (descent, run-in and part of the first line) on the CasADi VM: the compiled
    # engine would first spend ~30 s compiling into the session's empty code cache
    root = Path(__file__).resolve().parents[1]
    res = run(load_scenario(root / "scenarios" / "survey.toml", overrides={"scenario": {"duration": 100.0}}),
              native=False)
    cols, data = res.columns, res.data
    poses = data[:, [cols.index(k) for k in ("x", "y", "z", "phi", "theta", "psi", "altitude")]]
    poses = poses[np.isfinite(poses[:, 6])][::2]
    assert poses.shape[0] > 600
    seabed, camera = res.extra["seabed"], res.scenario.params.camera
    grads = seabed.gradient(poses[:, 0], poses[:, 1])
    R = rotations(poses[:, 3:6])
    rasters, news = _three_ways(res.scenario.survey.coverage_raster, poses[:, :6], poses[:, 6], camera, grads, R)
    _assert_same(rasters, news)
    assert rasters[0].fraction() > 0.05  # the run reached the rectangle and imaged part of it


@pytest.mark.parametrize("heading", [0.0, 0.7])
def test_update_many_matches_sequential_updates_on_random_tilted_poses(heading, monkeypatch):
    from rovctl.mission import survey
    from rovctl.vessel.model import rotations

    # small chunks and fill blocks, so the batching paths are exercised too
    monkeypatch.setattr(survey, "_CHUNK", 37)
    monkeypatch.setattr(survey, "_FILL_CELLS", 2000)
    rng = np.random.default_rng(7)
    n = 400
    camera = Camera(np.array([0.3, -0.1, 0.4]), math.radians(60.0), math.radians(46.0))
    etas = np.column_stack([rng.uniform(-3, 16, n), rng.uniform(-3, 10, n), rng.uniform(5, 10, n),
                            rng.uniform(-1.3, 1.3, n), rng.uniform(-0.8, 0.8, n), rng.uniform(-math.pi, math.pi, n)])
    etas[:40, 3:5] = 0.0  # level: with heading 0 and ψ ∈ {0, π/2}, edges parallel to the raster rows
    etas[:40:2, 5] = 0.0
    etas[1:40:2, 5] = math.pi / 2
    alts = rng.uniform(-0.5, 5.0, n)  # some below the camera, some above max_height
    grads = rng.uniform(-0.3, 0.3, (n, 2))
    grads[:40] = 0.0
    R = rotations(etas[:, 3:6])

    def make():
        return CoverageRaster((0.0, 0.0), (13.3, 7.1), heading, 0.1, max_height=4.0)

    rasters, news = _three_ways(make, etas, alts, camera, grads, R)
    _assert_same(rasters, news)
    assert 0 < rasters[0].n_skipped < n // 2 and rasters[0].fraction() > 0.2
    # without R: rotations(Θ) inside update_many gives the same matrices as rotation(Θ) per pose
    r = make()
    r.update_many(etas, alts, camera, grads)
    assert np.array_equal(r.grid, rasters[0].grid)
    assert r.update_many(np.zeros((0, 6)), [], camera, np.zeros((0, 2))) == 0 and r.n_updates == n


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_moved_rows_keeps_every_pose_within_a_step_of_a_drawn_one(seed):
    """The coverage drawing rule, checked against its definition on a random walk with slow and fast
    stretches and NaN altitudes: rows with a NaN altitude are never drawn; every finite row is within one
    step (per column) of the last drawn row at or before it; every drawn row after the first is more than one
    step from the previous drawn row (so nothing is drawn twice). Exact comparisons: the rule is a threshold."""
    from rovctl.mission.simulate import _COVERAGE_STEP, _moved_rows

    rng = np.random.default_rng(seed)
    n = 5000
    speed = np.repeat(rng.choice([0.0, 0.002, 0.02, 0.2], size=n // 100), 100)[:, None]
    poses = np.cumsum(rng.standard_normal((n, 7)) * speed * _COVERAGE_STEP, axis=0)
    poses[rng.random(n) < 0.05, 6] = np.nan
    drawn = _moved_rows(poses, _COVERAGE_STEP)
    finite = np.flatnonzero(np.isfinite(poses[:, 6]))
    assert np.all(np.isfinite(poses[drawn, 6])) and drawn[0] == finite[0]
    last = drawn[np.searchsorted(drawn, finite, side="right") - 1]  # the last drawn row at or before each row
    assert np.all(np.max(np.abs(poses[finite] - poses[last]) / _COVERAGE_STEP, axis=1) <= 1.0)
    assert np.all(np.max(np.abs(np.diff(poses[drawn], axis=0)) / _COVERAGE_STEP, axis=1) > 1.0)
    assert 100 < drawn.size < finite.size  # the walk has stretches of both kinds
