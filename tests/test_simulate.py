"""The stereo-pair simulator (processing/core/simulation/simulate.py) and the DEM sampler (dem.py).

The simulator is the reference forward model of the project: these tests check its
physics independently of its code (angles recomputed here from the ECEF geometry,
radial displacement from the nadir point, inverse distortion, noise statistics,
camera file round trip, the sign and growth of the uncorrected height error).
"""
import math
import time

import numpy as np
import pytest

from stereo_refraction.processing.core.formats import cameras, dem
from stereo_refraction.processing.core.geometry import geodesy, projection, rays
from stereo_refraction.processing.core.physics import refraction
from stereo_refraction.processing.core.simulation import simulate

LON0, LAT0 = 13.4, 52.5


def sim(mission="genov", **kw):
    kw.setdefault("center_lon", LON0)
    kw.setdefault("center_lat", LAT0)
    return simulate.simulate_pair(mission, **kw)


def up(lon, lat):
    return geodesy.enu_basis(lon, lat)[..., :, 2]


# ----------------------------------------------------------------------------- presets

def test_presets_match_the_interface():
    m = simulate.MISSIONS
    assert set(m) == {"genov", "metric_camera", "kh9", "aerial"}
    assert (m["genov"].focal_length_mm, m["genov"].height_m) == (200.0, 240000.0)
    assert (m["metric_camera"].focal_length_mm, m["metric_camera"].format_mm,
            m["metric_camera"].height_m) == (305.0, (230.0, 230.0), 250000.0)
    assert (m["kh9"].focal_length_mm, m["kh9"].format_mm, m["kh9"].height_m) == (
        305.0, (230.0, 460.0), 170000.0)
    assert (m["aerial"].focal_length_mm, m["aerial"].format_mm, m["aerial"].height_m) == (
        153.0, (230.0, 230.0), 3000.0)
    models = {p.distortion["model"] for p in m.values()}
    assert {"radial_table", "brown", "photogrammetric"} <= models


@pytest.mark.parametrize("name", list(simulate.MISSIONS))
def test_preset_distortion_is_a_few_micrometres(name):
    p = simulate.MISSIONS[name]
    cam = cameras.Camera.create(name, p.focal_length_mm, p.format_mm, distortion_spec=p.distortion)
    corner = 0.5 * math.hypot(*p.format_mm)
    r = np.linspace(0, corner, 200)
    dr_um = cam.distortion.radial_dr_mm(r) * 1000.0
    assert 0.5 < np.max(np.abs(dr_um)) < 10.0
    assert not np.any(cam.distortion.outside_table(r))
    xs, ys = np.meshgrid(np.linspace(-p.format_mm[0] / 2, p.format_mm[0] / 2, 21),
                         np.linspace(-p.format_mm[1] / 2, p.format_mm[1] / 2, 21))
    xd, yd = cam.distortion.distort(xs, ys)
    assert np.max(np.hypot(xd - xs, yd - ys)) < 0.010


# ----------------------------------------------------------------------------- geometry

@pytest.mark.parametrize("name", list(simulate.MISSIONS))
def test_no_refraction_no_distortion_gives_the_truth(name):
    r = sim(name, refraction_model="none", distortion=False, tilt_deg=1.5,
            flight_azimuth_deg=30.0)
    assert r["n_points"] == 441
    err = np.linalg.norm(r["ecef"] - r["ecef_ref"], axis=-1)
    assert err.max() < 1e-6
    assert r["miss"].max() < 1e-6
    assert np.abs(r["h"] - r["h_ref"]).max() < 1e-6
    assert r["rmse_uncorrected_m"] < 1e-6


def test_pair_geometry_base_and_kappa():
    r = sim("genov", distortion=False, flight_azimuth_deg=90.0)
    L, R = r["photos"]["L"], r["photos"]["R"]
    # B = (1 - 0.6) * 230 mm * H/f
    assert r["base_m"] == pytest.approx(0.4 * 230 * 240000 / 200, rel=1e-12)
    d, azi = geodesy.geodesic_inverse(L.lon_deg, L.lat_deg, R.lon_deg, R.lat_deg)
    assert float(d) == pytest.approx(r["base_m"], abs=1e-6)
    assert L.h_m == R.h_m == 240000.0
    # midpoint of the nadir points is the centre (on the geodesic)
    d1, _ = geodesy.geodesic_inverse(LON0, LAT0, L.lon_deg, L.lat_deg)
    assert float(d1) == pytest.approx(r["base_m"] / 2, abs=1e-6)
    # x of the left photo points toward the right photo, y 90 deg counter-clockwise
    xr, yr, front = projection.object_to_image(L.r_image_to_ecef, L.position_ecef, 200.0,
                                                (0, 0), R.position_ecef[None, :])
    assert front[0] and xr[0] > 0 and abs(yr[0]) < 1e-6 * abs(xr[0])
    # the model lies between the nadir points: left x1 > x2 (x-parallax positive)
    assert np.all(r["x1"] - r["x2"] > 0)


def test_flight_azimuth_turns_the_grid_and_kappa():
    a = sim("aerial", refraction_model="none", distortion=False, flight_azimuth_deg=0.0)
    L, R = a["photos"]["L"], a["photos"]["R"]
    assert R.lat_deg > L.lat_deg and abs(R.lon_deg - L.lon_deg) < 1e-9
    assert L.kappa_deg == pytest.approx(90.0, abs=1e-6)
    e = sim("aerial", refraction_model="none", distortion=False, flight_azimuth_deg=90.0)
    # the same image coordinates whatever the flight direction (same scene layout)
    np.testing.assert_allclose(np.sort(a["x1"]), np.sort(e["x1"]), atol=2e-3)


def test_tilt_gives_different_attitudes():
    r = sim("genov", tilt_deg=2.0)
    L, R = r["photos"]["L"], r["photos"]["R"]
    assert (L.omega_deg, L.phi_deg) == (2.0, -1.0)
    assert (R.omega_deg, R.phi_deg) == (-1.0, 2.0)
    # kappa = 90 deg - flight azimuth at each photo (meridian convergence) +- t/4
    _, az_l = geodesy.geodesic_inverse(L.lon_deg, L.lat_deg, R.lon_deg, R.lat_deg)
    _, az_r = geodesy.geodesic_inverse(R.lon_deg, R.lat_deg, L.lon_deg, L.lat_deg)
    assert L.kappa_deg == pytest.approx(90.0 - float(az_l) + 0.5, abs=1e-9)
    assert R.kappa_deg == pytest.approx(90.0 - (float(az_r) + 180.0) - 0.5, abs=1e-9)
    assert abs(L.kappa_deg - R.kappa_deg - 1.0) > 1.0     # convergence 1.29 deg at 52.5 N


@pytest.mark.parametrize("name", list(simulate.MISSIONS))
@pytest.mark.parametrize("tilt", [0.0, 3.0])
def test_all_image_points_inside_the_format(name, tilt):
    r = sim(name, tilt_deg=tilt, noise_um=5.0, grid=15)
    w, h = simulate.MISSIONS[name].format_mm
    for x, y in ((r["x1"], r["y1"]), (r["x2"], r["y2"])):
        assert np.all(np.abs(x) <= w / 2) and np.all(np.abs(y) <= h / 2)
    assert r["n_points"] + r["n_dropped"] == 225
    if r["n_dropped"]:
        assert any("dropped" in w for w in r["warnings"])


def test_points_outside_the_format_are_dropped_and_counted():
    # 10 deg tilts push part of the grid out of the photos
    r = sim("metric_camera", tilt_deg=10.0, grid=11)
    assert r["n_dropped"] > 0
    assert r["n_points"] == 121 - r["n_dropped"] == len(r["x1"])
    assert any(f"{r['n_dropped']} of 121" in w for w in r["warnings"])


# ----------------------------------------------------------------------------- refraction

@pytest.mark.parametrize("tilt", [0.0, 2.0])
def test_refraction_angle_is_lambda_in_the_chord_nadir_plane(tilt):
    r = sim("metric_camera", distortion=False, tilt_deg=tilt)
    for k, pid in ((1, "L"), (2, "R")):
        ph = r["photos"][pid]
        # independent: zenith at the ground from the ECEF geometry, lambda by direct trace
        chord_up = ph.position_ecef - r["ecef_ref"]
        zen = np.arccos(np.einsum("ij,ij->i", up(r["lon_ref"], r["lat_ref"]),
                                  chord_up / np.linalg.norm(chord_up, axis=1)[:, None]))
        np.testing.assert_allclose(r[f"zenith{k}"], zen, atol=1e-12)
        lam = refraction.trace_direct(zen, ph.h_m, r["h_ref"])
        np.testing.assert_allclose(r[f"lambda{k}"], lam, rtol=1e-12, atol=1e-15)
        assert np.all(lam[zen > 0.01] > 1e-7)
        obs = projection.image_to_ray(ph.r_image_to_ecef, 305.0, (0, 0),
                                      r[f"x{k}"], r[f"y{k}"])
        chord = -chord_up
        np.testing.assert_allclose(rays.angle_between(obs, chord), lam, rtol=1e-6, atol=1e-12)
        nadir = -up(ph.lon_deg, ph.lat_deg)
        triple = np.einsum("ij,ij->i", rays.unit(obs), np.cross(rays.unit(chord), nadir))
        assert np.all(np.abs(triple) < 1e-12)
        # away from nadir by lambda
        np.testing.assert_allclose(rays.angle_between(obs, nadir[None, :])
                                   - rays.angle_between(chord, nadir[None, :]), lam,
                                   rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("tilt", [0.0, 3.0])
def test_image_points_move_radially_outward_from_the_nadir_point(tilt):
    kw = dict(distortion=False, tilt_deg=tilt)
    r = sim("aerial", **kw)
    r0 = sim("aerial", refraction_model="none", **kw)
    assert r["n_points"] > 400
    # compare the same grid nodes
    assert np.array_equal(r["row"], r0["row"]) and np.array_equal(r["col"], r0["col"])
    for k, pid in ((1, "L"), (2, "R")):
        ph = r["photos"][pid]
        nadir = -up(ph.lon_deg, ph.lat_deg)
        nx, ny, _ = projection.object_to_image(ph.r_image_to_ecef, ph.position_ecef, 153.0,
                                               (0, 0), ph.position_ecef + 1000.0 * nadir)
        px, py = r0[f"x{k}"] - nx, r0[f"y{k}"] - ny
        dx, dy = r[f"x{k}"] - r0[f"x{k}"], r[f"y{k}"] - r0[f"y{k}"]
        rad = np.hypot(px, py)
        far = rad > 5.0
        along = (dx * px + dy * py)[far] / rad[far]
        cross = (dx * py - dy * px)[far] / rad[far]
        assert np.all(along > 0)                       # outward
        assert np.all(np.abs(cross) < 1e-6 * along + 1e-12)   # radial
        if tilt == 0:
            # vertical photo: nadir point = principal point, r = f tan(theta)
            assert abs(float(nx)) < 1e-9 and abs(float(ny)) < 1e-9
            theta = np.arctan(rad / 153.0)
            expect = 153.0 * (np.tan(theta + r[f"lambda{k}"]) - np.tan(theta))
            np.testing.assert_allclose(np.hypot(dx, dy), expect, rtol=1e-6, atol=1e-12)


def test_refraction_makes_points_appear_higher():
    """Outward displacement in both photos increases the x-parallax x1 - x2: the
    intersected point comes closer to the cameras, i.e. higher than the truth
    (Genov's ΔRz > 0 is a correction downward)."""
    r = sim("genov", distortion=False)
    r0 = sim("genov", distortion=False, refraction_model="none")
    assert np.all((r["x1"] - r["x2"]) > (r0["x1"] - r0["x2"]))
    dh = r["h"] - r["h_ref"]
    assert np.all(dh > 0)
    assert 1.0 < dh.mean() < 20.0


def test_height_error_grows_with_mission_height():
    means = []
    for height in (1e3, 3e3, 1e4, 3e4, 1e5, 2.5e5, 6e5):
        r = sim(dict(focal_length_mm=305.0, format_mm=(230.0, 230.0), height_m=height),
                distortion=False, grid=11)
        means.append(np.mean(r["h"] - r["h_ref"]))
    assert all(b > a for a, b in zip(means, means[1:])), means
    assert means[0] > 0


@pytest.mark.parametrize("model", ["kustin", "saastamoinen", "ardc"])
def test_formula_models_are_used_as_given(model):
    r = sim("metric_camera", refraction_model=model, distortion=False, grid=5)
    lam = refraction.get_model(model).angle(r["zenith1"], 250000.0, 0.0)
    np.testing.assert_allclose(r["lambda1"], lam, rtol=1e-12)
    assert r["refraction_method"] == "formula"


def test_dense_raytrace_grid_agrees_with_direct_trace():
    rng = np.random.default_rng(1)
    z = np.arctan(rng.uniform(0.0, 0.9, 3000))
    hg = rng.uniform(-100.0, 2500.0, 3000)
    for ha in (3000.0, 250000.0):
        direct, m1 = simulate.raytrace_angles(z, ha, np.minimum(hg, ha - 10), method="direct")
        grid, m2 = simulate.raytrace_angles(z, ha, np.minimum(hg, ha - 10), method="grid")
        assert (m1, m2) == ("direct", "grid")
        big = direct > 1e-8
        assert np.max(np.abs(grid[big] / direct[big] - 1)) < 1e-4
        assert np.max(np.abs(grid - direct)) < 1e-10
    const, _ = simulate.raytrace_angles(z, 170000.0, 0.0, method="grid")
    direct, _ = simulate.raytrace_angles(z, 170000.0, 0.0, method="direct")
    np.testing.assert_allclose(const, direct, rtol=1e-4, atol=1e-12)


def test_a_million_points_in_seconds():
    t = time.perf_counter()
    r = sim("metric_camera", grid=1000, noise_um=2.0)
    elapsed = time.perf_counter() - t
    assert r["n_points"] == 1_000_000
    assert r["refraction_method"] == "grid"
    assert np.all(np.isfinite(r["h"]))
    assert elapsed < 30.0, elapsed


# ----------------------------------------------------------------------------- distortion, noise

@pytest.mark.parametrize("name", list(simulate.MISSIONS))
def test_undistorting_the_measurements_gives_the_refraction_only_coordinates(name):
    r = sim(name, tilt_deg=1.0)
    r0 = sim(name, tilt_deg=1.0, distortion=False)
    assert r["camera"].distortion.name == simulate.MISSIONS[name].distortion["model"]
    assert r0["camera"].distortion.name == "none"
    for k in (1, 2):
        x, y, ok = r["camera"].distortion.undistort(r[f"x{k}"], r[f"y{k}"])
        assert ok.all()
        np.testing.assert_allclose(x, r0[f"x{k}"], atol=1e-8)
        np.testing.assert_allclose(y, r0[f"y{k}"], atol=1e-8)
        shift = np.hypot(r[f"x{k}"] - r0[f"x{k}"], r[f"y{k}"] - r0[f"y{k}"])
        assert shift.max() > 5e-4           # the distortion was really applied
    # uncorrected software ignores the distortion: the rays miss each other
    assert r["miss"].max() > r0["miss"].max()


def test_noise_has_the_requested_sigma():
    a = sim("genov", grid=61, noise_um=3.0, seed=7)
    b = sim("genov", grid=61, noise_um=0.0, seed=7)
    d = np.concatenate([a[k] - b[k] for k in ("x1", "y1", "x2", "y2")]) * 1000.0
    assert d.size == 4 * 3721
    assert np.std(d) == pytest.approx(3.0, rel=0.04)
    assert abs(np.mean(d)) < 0.15
    c = sim("genov", grid=61, noise_um=3.0, seed=7)
    # the same seed gives the same noise: the same numbers to 1e-9 mm.  Not bit for
    # bit: numpy's SIMD kernels (SVML trig, vectorized loops) may round the last bit
    # differently depending on the arrays' memory alignment, which varies with the
    # process's history
    np.testing.assert_allclose(a["x1"], c["x1"], rtol=0, atol=1e-9)
    e = sim("genov", grid=61, noise_um=3.0, seed=8)
    assert not np.array_equal(a["x1"], e["x1"])


# ----------------------------------------------------------------------------- camera file

def test_camera_json_round_trip(tmp_path):
    r = sim("kh9", tilt_deg=2.0)
    path = tmp_path / "cams.json"
    simulate.write_cameras(r, str(path))
    cs = cameras.load_cameras(str(path))
    assert cs.pairs == [("L", "R")]
    cam = cs.cameras["kh9"]
    assert cam.focal_length_mm == 305.0 and cam.format_mm == (230.0, 460.0)
    assert cam.distortion.name == "brown"
    for pid in ("L", "R"):
        a, b = r["photos"][pid], cs.photos[pid]
        np.testing.assert_allclose(b.position_ecef, a.position_ecef, atol=1e-6)
        np.testing.assert_allclose(b.r_image_to_ecef, a.r_image_to_ecef, atol=1e-12)
        assert (b.omega_deg, b.phi_deg, b.kappa_deg) == (a.omega_deg, a.phi_deg, a.kappa_deg)
    # the loaded cameras reproduce the uncorrected intersection
    from stereo_refraction.processing.core.geometry import intersection

    L, R = cs.photos["L"], cs.photos["R"]
    d1 = projection.image_to_ray(L.r_image_to_ecef, 305.0, (0, 0), r["x1"], r["y1"])
    d2 = projection.image_to_ray(R.r_image_to_ecef, 305.0, (0, 0), r["x2"], r["y2"])
    p = intersection.intersect_rays(L.position_ecef, d1, R.position_ecef, d2)["point"]
    assert np.abs(p - r["ecef"]).max() < 1e-5
    # distortion=False: the camera file carries no distortion
    r0 = sim("kh9", distortion=False, grid=3)
    simulate.write_cameras(r0, str(tmp_path / "c0.json"))
    assert cameras.load_cameras(str(tmp_path / "c0.json")).cameras["kh9"].distortion.name == "none"


# ----------------------------------------------------------------------------- validation

@pytest.mark.parametrize("kw,name", [({"grid": 1}, "grid"), ({"grid": 2.5}, "grid"),
                                     ({"overlap_pct": 0}, "overlap_pct"),
                                     ({"overlap_pct": 100}, "overlap_pct"),
                                     ({"noise_um": -1}, "noise_um"),
                                     ({"center_lat": 91}, "center_lat"),
                                     ({"ground_height_m": 300000}, "ground_height_m"),
                                     ({"refraction_model": "magic"}, "magic")])
def test_bad_arguments_name_themselves(kw, name):
    with pytest.raises(ValueError) as err:
        sim("genov", **kw)
    assert name in str(err.value)


def test_unknown_mission():
    with pytest.raises(ValueError, match="unknown mission"):
        sim("apollo")


def test_high_latitude_and_antimeridian():
    for lon, lat in ((179.9, 10.0), (-60.0, 85.0), (0.0, -89.0)):
        r = sim("metric_camera", center_lon=lon, center_lat=lat, refraction_model="none",
                distortion=False, grid=5)
        assert np.abs(r["ecef"] - r["ecef_ref"]).max() < 1e-6
        assert np.all(np.abs(r["lon"]) <= 180.0)


# ----------------------------------------------------------------------------- DEM

def _geotiff(path, epsg, gt, values, nodata=None):
    import dsm_testing

    return dsm_testing.write_tif(path, values, gt, f"EPSG:{epsg}", nodata=nodata)


def test_dem_sampler_geographic_bilinear_nodata_outside(tmp_path):
    # 0.01 deg pixels, upper-left corner (13.0, 53.0); values linear in lon, lat at
    # the pixel centres -> bilinear interpolation is exact
    ny, nx = 80, 100
    lon_c = 13.0 + 0.01 * (np.arange(nx) + 0.5)
    lat_c = 53.0 - 0.01 * (np.arange(ny) + 0.5)
    vals = 100.0 + 2000.0 * (lon_c[None, :] - 13.0) - 500.0 * (lat_c[:, None] - 52.5)
    vals[10, 20] = -9999.0
    path = _geotiff(tmp_path / "geo.tif", 4326, (13.0, 0.01, 0, 53.0, 0, -0.01), vals, -9999.0)
    d = dem.DemSampler(path)
    lon = np.array([13.123, 13.5, 13.987, 13.3])
    lat = np.array([52.5, 52.77, 52.3, 52.45])
    np.testing.assert_allclose(d.sample(lon, lat),
                               100.0 + 2000.0 * (lon - 13.0) - 500.0 * (lat - 52.5), atol=1e-9)
    # pixel centre exactly
    assert float(d.sample(lon_c[3], lat_c[7])) == pytest.approx(vals[7, 3], abs=1e-9)
    # outside the raster, and next to the nodata pixel
    out = d.sample([12.9, 13.5, 14.01, 13.5], [52.5, 53.01, 52.5, 52.19])
    assert np.all(np.isnan(out))
    assert np.isnan(d.sample(lon_c[20], lat_c[10]))
    assert np.isnan(d.sample(lon_c[20] + 0.004, lat_c[10] - 0.004))
    # 2D arrays keep their shape
    assert d.sample(np.full((2, 3), 13.5), np.full((2, 3), 52.6)).shape == (2, 3)


def _wgs84_to_utm33():
    """osr transformation EPSG:4326 → EPSG:32633, both in lon/lat (x/y) order."""
    from osgeo import osr

    geo = osr.SpatialReference()
    geo.ImportFromEPSG(4326)
    geo.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    utm = osr.SpatialReference()
    utm.ImportFromEPSG(32633)
    utm.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    return osr.CoordinateTransformation(geo, utm)


def test_dem_sampler_utm(tmp_path):
    # UTM 33N, 100 m pixels around (13.4, 52.5); heights linear in easting, northing
    ct = _wgs84_to_utm33()
    e0, n0, _ = ct.TransformPoint(13.4, 52.5)
    x0, y0 = e0 - 20000.0, n0 + 20000.0
    e_c = x0 + 100.0 * (np.arange(400) + 0.5)
    n_c = y0 - 100.0 * (np.arange(400) + 0.5)

    def height(e, n):
        return 50.0 + 0.01 * (e - e0) + 0.02 * (n - n0)

    vals = height(e_c[None, :], n_c[:, None])
    path = _geotiff(tmp_path / "utm.tif", 32633, (x0, 100.0, 0, y0, 0, -100.0), vals)
    d = dem.DemSampler(path)
    assert not d.is_geographic
    lon = np.array([13.4, 13.5, 13.3, 13.45])
    lat = np.array([52.5, 52.55, 52.42, 52.6])
    pts = np.array(ct.TransformPoints(np.stack([lon, lat], 1)))
    np.testing.assert_allclose(d.sample(lon, lat), height(pts[:, 0], pts[:, 1]), atol=1e-6)
    assert np.isnan(d.sample(14.5, 52.5))


def test_dem_sampler_bad_file_names_it(tmp_path):
    bad = tmp_path / "not_a_dem.tif"
    bad.write_text("hello")
    with pytest.raises(ValueError, match="not_a_dem.tif"):
        dem.DemSampler(str(bad))
    with pytest.raises(ValueError, match="missing.tif"):
        dem.DemSampler(str(tmp_path / "missing.tif"))


def test_simulation_on_dem_terrain(tmp_path):
    # a hill in UTM 33N under the aerial preset (3 km): heights 200..700 m
    e0, n0, _ = _wgs84_to_utm33().TransformPoint(LON0, LAT0)
    e = e0 - 3000.0 + 20.0 * (np.arange(300) + 0.5)
    n = n0 + 3000.0 - 20.0 * (np.arange(300) + 0.5)
    hill = 200.0 + 500.0 * np.exp(-((e[None, :] - e0) ** 2 + (n[:, None] - n0) ** 2) / 1000.0 ** 2)
    path = _geotiff(tmp_path / "hill.tif", 32633, (e0 - 3000.0, 20.0, 0, n0 + 3000.0, 0, -20.0),
                    hill)
    d = dem.DemSampler(path)
    r = sim("aerial", dem=d, distortion=False)
    assert r["ground_height_ref_m"] == pytest.approx(700.0, abs=1.0)
    assert r["flying_height_m"] == pytest.approx(3000.0 - r["ground_height_ref_m"])
    np.testing.assert_allclose(r["h_ref"], d.sample(r["lon_ref"], r["lat_ref"]), atol=1e-9)
    assert r["h_ref"].max() - r["h_ref"].min() > 200.0
    assert np.all(r["h"] > r["h_ref"])             # refraction: points appear higher
    # the zenith angles and lambda follow the terrain (lambda uses each point's height)
    lam = refraction.trace_direct(r["zenith1"], 3000.0, r["h_ref"])
    np.testing.assert_allclose(r["lambda1"], lam, rtol=1e-12, atol=1e-16)
    r0 = sim("aerial", dem=d, distortion=False, refraction_model="none")
    assert np.abs(r0["ecef"] - r0["ecef_ref"]).max() < 1e-6
    # a big grid on the DEM takes the dense trace table (heights vary)
    big = sim("aerial", dem=d, distortion=False, grid=150)
    assert big["refraction_method"] == "grid"
    sel = (big["row"] % 7 == 0) & (big["col"] % 7 == 0)
    lam = refraction.trace_direct(big["zenith2"][sel], 3000.0, big["h_ref"][sel])
    np.testing.assert_allclose(big["lambda2"][sel], lam, rtol=1e-4, atol=1e-12)


def test_dem_without_height_at_the_centre(tmp_path):
    vals = np.full((10, 10), 100.0)
    path = _geotiff(tmp_path / "far.tif", 4326, (0.0, 0.1, 0, 1.0, 0, -0.1), vals)
    with pytest.raises(ValueError, match="dem"):
        sim("aerial", dem=dem.DemSampler(path))
