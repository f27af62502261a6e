"""Tests of ehas.models.road: ISO 8608 roads, bump test, CSV profiles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import coherence, welch

from ehas.errors import ParameterError
from ehas.models.road import (
    ISO8608_CLASSES,
    N0,
    N00,
    BumpTest,
    Iso8608Road,
    RoadProfile,
    bump_road,
    iso8608_class_bounds,
    iso8608_psd,
    iso8608_road,
    load_road_csv,
    ou_coefficients,
    road_psd,
)

WHEELBASE = 2.7  # m, a typical passenger-car a + b


# ---------------------------------------------------------------------------------------
# classes
# ---------------------------------------------------------------------------------------
def test_class_values_follow_factor_four_and_bounds_are_log_midpoints() -> None:
    # ISO 8608: class means grow by a factor 4 from A = 16e-6 m^3.
    for k, name in enumerate("ABCDEFGH"):
        assert ISO8608_CLASSES[name] == pytest.approx(16e-6 * 4**k, rel=1e-12)
    # Bounds: geometric means of neighbouring class means; A open below, H open above.
    names = "ABCDEFGH"
    for lo_name, hi_name in zip(names[:-1], names[1:], strict=True):
        mid = math.sqrt(ISO8608_CLASSES[lo_name] * ISO8608_CLASSES[hi_name])
        assert iso8608_class_bounds(lo_name)[1] == pytest.approx(mid, rel=1e-12)
        assert iso8608_class_bounds(hi_name)[0] == pytest.approx(mid, rel=1e-12)
    assert iso8608_class_bounds("A")[0] == 0.0
    assert iso8608_class_bounds("H")[1] == math.inf
    assert iso8608_class_bounds("C") == pytest.approx((128e-6, 512e-6), rel=1e-12)


def test_class_table_and_constants_are_immutable() -> None:
    with pytest.raises(TypeError):
        ISO8608_CLASSES["C"] = 1.0  # type: ignore[index]
    assert (N0, N00) == (0.1, 0.011)


def test_generated_psd_equals_class_value_at_n0_and_iso_slope() -> None:
    # Analytic: road_psd is the ISO line at n0 and tends to its -2 slope for n >> n00.
    g = ISO8608_CLASSES["D"]
    assert road_psd(N0, "D") == pytest.approx(g, rel=1e-12)
    assert iso8608_psd(N0, "D") == pytest.approx(g, rel=1e-12)
    n = np.array([1.0, 10.0])
    expected = (N0**2 + N00**2) * n**2 / (N0**2 * (n**2 + N00**2))
    np.testing.assert_allclose(road_psd(n, "D") / iso8608_psd(n, "D"), expected, rtol=1e-12)
    # ... which tends to 1 + (n00/n0)^2 = 1.0121 for n >> n00
    assert road_psd(1e4, "D") / iso8608_psd(1e4, "D") == pytest.approx(1 + (N00 / N0) ** 2)


# ---------------------------------------------------------------------------------------
# ISO 8608 random road: spectrum, variance, delay, tracks, seeds
# ---------------------------------------------------------------------------------------
def _spatial_welch(x: np.ndarray, dt: float, speed: float, nperseg: int):
    """One-sided Welch PSD converted to spatial frequency: n = f/v, G_d(n) = v G(f)."""
    f, p = welch(x, fs=1.0 / dt, nperseg=nperseg)
    return f[1:] / speed, p[1:] * speed


@pytest.fixture(scope="module")
def long_roads() -> dict[str, object]:
    # 1000 s at 20 m/s = 20 km of road; dt = 0.01 s puts the Nyquist at 2.5 1/m, well
    # above the 1 1/m of the slope check, and the three records take ~0.3 s in all.
    return {
        mode: iso8608_road("C", 20.0, 1000.0, 0.01, WHEELBASE, seed=11, track=mode)
        for mode in ("independent", "coherent", "partial")
    }


@pytest.mark.parametrize("mode", ["independent", "coherent", "partial"])
@pytest.mark.parametrize("corner", [0, 1])
def test_welch_psd_matches_class_value_at_n0(long_roads, mode: str, corner: int) -> None:
    road = long_roads[mode]
    speed, dt = road.speed, 0.01
    n, g = _spatial_welch(road.heights[:, corner], dt, speed, nperseg=8192)
    # Band n0/1.25 .. 1.25 n0; each bin is multiplied by (n/n0)^2 to undo the -2 slope,
    # so the band mean estimates G_d(n0) itself rather than a slope-weighted average
    # (the residual n00 term is 1.2 % at the band edges; corrected with road_psd).
    band = (n > N0 / 1.25) & (n < N0 * 1.25)
    est = np.mean(g[band] * road_psd(N0, "C") / road_psd(n[band], "C"))
    # Why 10 %: 8192-sample segments, 50 % overlap -> 23 averaged Hann segments, i.e.
    # a per-bin relative standard deviation of ~1/sqrt(23 * 0.9) = 0.22; the band holds
    # ~74 bins of which about half are independent (Hann main lobe), giving a relative
    # standard error of ~0.22/sqrt(37) = 3.6 %.  10 % is ~3 standard errors.
    assert est == pytest.approx(ISO8608_CLASSES["C"], rel=0.10)


def test_welch_psd_slope_is_minus_two(long_roads) -> None:
    road = long_roads["independent"]
    speed, dt = road.speed, 0.01
    n, g = _spatial_welch(road.heights[:, 0], dt, speed, nperseg=8192)
    # Exact spectrum of the sampled process (an AR(1) x+ = phi x + sigma_d xi), converted
    # to spatial frequency; unlike road_psd it contains the aliasing of the sampling,
    # which lifts the PSD by ~7 % at 1 1/m (Nyquist 2.5 1/m) and flattens the slope.
    a, b = ou_coefficients(ISO8608_CLASSES["C"], speed)
    phi = math.exp(-a * dt)
    var_d = b * b / (2 * a) * (1 - phi**2)

    def sampled_psd(nn: np.ndarray) -> np.ndarray:
        return 2 * speed * var_d * dt / np.abs(1 - phi * np.exp(-2j * np.pi * nn * speed * dt)) ** 2

    edges = np.geomspace(0.05, 1.0, 13)
    centres, means, model, cont = [], [], [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (n >= lo) & (n < hi)
        centres.append(math.sqrt(lo * hi))
        means.append(g[sel].mean())
        model.append(sampled_psd(n[sel]).mean())
        cont.append(road_psd(n[sel], "C").mean())
    logc = np.log(centres)
    slope = np.polyfit(logc, np.log(means), 1)[0]
    slope_sampled = np.polyfit(logc, np.log(model), 1)[0]
    slope_cont = np.polyfit(logc, np.log(cont), 1)[0]
    # The continuous model slope is -2 n^2/(n^2 + n00^2): -1.99 on this band (analytic).
    assert slope_cont == pytest.approx(-2.0, abs=0.02)
    # Aliasing flattens it by ~0.03; the fitted slope must be within 0.1 of -2 overall ...
    assert slope == pytest.approx(-2.0, abs=0.1)
    # ... and close to the sampled-process slope.  Each log-band mean carries >= 37 bins
    # x 23 segments, a log standard error <= 4 %, so the 1.3-decade fit has a slope
    # standard error ~0.015 (0.016 measured over 20 seeds); 0.05 is > 3 of it.
    assert slope == pytest.approx(slope_sampled, abs=0.05)


def test_exact_ou_step_has_exact_stationary_variance() -> None:
    # a dt = 2 pi n00 v dt = 0.276 is coarse on purpose: an Euler step would give the
    # variance b^2/(a (2 - a dt)), 16 % too high; the exact step must have none of that.
    speed, dt = 20.0, 0.2
    road = iso8608_road("B", speed, 20000.0, dt, WHEELBASE, seed=3)
    x = road.heights[:, 0]
    a, b = ou_coefficients(ISO8608_CLASSES["B"], speed)
    var = b * b / (2 * a)
    # Independent expectation: Parseval, the integral of road_psd over n in [0, inf).
    var_psd = ISO8608_CLASSES["B"] * (N0**2 + N00**2) * math.pi / (2 * N00)
    assert var == pytest.approx(var_psd, rel=1e-12)
    # Standard error of the sample variance of an AR(1) with phi = exp(-a dt):
    # var * sqrt(2 (1 + phi^2) / ((1 - phi^2) N)) = 0.86 % here; allow 4 standard errors.
    phi = math.exp(-a * dt)
    se = var * math.sqrt(2 * (1 + phi**2) / ((1 - phi**2) * x.size))
    assert abs(np.mean(x**2) - var) < 4 * se
    euler_var = b * b / (a * (2 - a * dt))
    assert abs(euler_var - var) > 10 * se  # the test can tell exact from Euler


def test_lag_one_autocorrelation_is_exp_minus_a_dt() -> None:
    speed, dt = 15.0, 0.05
    road = iso8608_road("A", speed, 4000.0, dt, WHEELBASE, seed=5)
    x = road.heights[:, 1]
    a, _ = ou_coefficients(ISO8608_CLASSES["A"], speed)
    rho = np.dot(x[1:], x[:-1]) / np.dot(x, x)
    # Std of a lag-1 autocorrelation estimate of an AR(1): sqrt((1 - rho^2)/N) * an
    # inflation of ~ sqrt((1 + phi^2)/(1 - phi^2)) for the slow decay = 0.006; allow 0.02.
    assert rho == pytest.approx(math.exp(-a * dt), abs=0.02)


@pytest.mark.parametrize("mode", ["independent", "coherent", "partial"])
def test_rear_wheels_are_front_track_delayed_exactly(mode: str) -> None:
    speed, dt = 20.0, 0.001
    road = iso8608_road("D", speed, 3.0, dt, WHEELBASE, seed=2, track=mode)
    d = round(WHEELBASE / (speed * dt))  # 135 samples
    h = road.heights
    np.testing.assert_array_equal(h[d:, 2], h[:-d, 0])
    np.testing.assert_array_equal(h[d:, 3], h[:-d, 1])
    # Second method: the cross-correlation of rear-left with front-left peaks at lag d.
    x, y = h[:, 0] - h[:, 0].mean(), h[:, 2] - h[:, 2].mean()
    lags = np.arange(0, 300)
    cc = [np.dot(x[: x.size - k], y[k:]) for k in lags]
    assert lags[int(np.argmax(cc))] == d


def test_rear_has_data_from_time_zero() -> None:
    road = iso8608_road("C", 10.0, 1.0, 0.01, WHEELBASE, seed=0)
    # 27-sample delay; the rear is generated, not padded: no constant run at the start.
    assert np.all(np.diff(road.heights[:28, 2]) != 0.0)


def test_coherent_tracks_identical_independent_uncorrelated(long_roads) -> None:
    h = long_roads["coherent"].heights
    np.testing.assert_array_equal(h[:, 0], h[:, 1])
    np.testing.assert_array_equal(h[:, 2], h[:, 3])
    hi = long_roads["independent"].heights
    r = np.corrcoef(hi[:, 0], hi[:, 1])[0, 1]
    # 20 km of road with a correlation length v/a = 1/(2 pi n00) = 14.5 m gives ~690
    # independent stretches, so the correlation of independent tracks has a standard
    # deviation ~ 1/sqrt(690/2) = 0.054; 0.2 is ~4 of it.
    assert abs(r) < 0.2


def test_partial_coherence_follows_model() -> None:
    # dt = 0.5 s at 20 m/s: 10 m per sample, Nyquist 0.05 1/m, enough for n ~ n_c.
    n_c, speed, dt = 0.01, 20.0, 0.5
    road = iso8608_road("C", speed, 40000.0, dt, WHEELBASE, seed=7, track="partial", n_c=n_c)
    f, coh = coherence(road.heights[:, 0], road.heights[:, 1], fs=1 / dt, nperseg=4096)
    n = f / speed
    for target in (0.004, 0.01, 0.02):
        band = (n > target / 1.1) & (n < target * 1.1)
        model = np.mean(n_c**2 / (n_c**2 + n[band] ** 2))
        # 80000 samples in 4096-segments with 50 % overlap: ~38 segments.  The coherence
        # estimate has a bias ~ (1 - g2)^2/38 <= 0.02 and a per-bin std
        # ~ sqrt(2 g2) (1 - g2)/sqrt(38) <= 0.08, averaged over >= 12 bins: 0.07 absolute.
        assert np.mean(coh[band]) == pytest.approx(model, abs=0.07)
    # The independent and coherent limits, same estimator: near 0 and exactly 1.
    ind = iso8608_road("C", speed, 40000.0, dt, WHEELBASE, seed=7)
    _, coh_ind = coherence(ind.heights[:, 0], ind.heights[:, 1], fs=1 / dt, nperseg=4096)
    assert np.mean(coh_ind[(n > 0.009) & (n < 0.011)]) < 0.1


def test_same_seed_same_road_different_seed_differs() -> None:
    a = iso8608_road("E", 25.0, 5.0, 0.005, WHEELBASE, seed=42, track="partial")
    b = iso8608_road("E", 25.0, 5.0, 0.005, WHEELBASE, seed=42, track="partial")
    c = iso8608_road("E", 25.0, 5.0, 0.005, WHEELBASE, seed=43, track="partial")
    np.testing.assert_array_equal(a.heights, b.heights)
    assert not np.allclose(a.heights, c.heights)
    s = Iso8608Road(road_class="E", speed=25.0, duration=5.0, seed=42, coherence="partial")
    np.testing.assert_array_equal(s.generate(0.005, WHEELBASE).heights, a.heights)


def test_rms_scales_as_sqrt_of_class_value() -> None:
    # Same seed -> same normalised noise, so the heights scale exactly by sqrt(G ratio).
    a = iso8608_road("A", 20.0, 2.0, 0.01, WHEELBASE, seed=1)
    c = iso8608_road("C", 20.0, 2.0, 0.01, WHEELBASE, seed=1)
    np.testing.assert_allclose(c.heights, 4.0 * a.heights, rtol=1e-12, atol=0)


# ---------------------------------------------------------------------------------------
# bump test
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("stagger", [True, False])
def test_bump_geometry_and_timing(stagger: bool) -> None:
    v, dt, start, length, height = 20 / 3.6, 1e-4, 2.0, 0.5, 0.03
    road = bump_road(v, 3.0, dt, WHEELBASE, start_distance=start, stagger=stagger)
    right = start + (WHEELBASE if stagger else 0.0)
    starts = [start / v, right / v, (start + WHEELBASE) / v, (right + WHEELBASE) / v]
    t = road.time
    for c in range(4):
        h = road.heights[:, c]
        assert h.max() == pytest.approx(height, abs=1e-12 + height * (v * dt) / (length / 2))
        on = np.flatnonzero(h > 0)
        # the nonzero samples are exactly those strictly inside the analytic contact
        # interval (start, start + length/v); 1e-9 s absorbs the rounding of k dt
        assert t[on[0] - 1] <= starts[c] + 1e-9 < t[on[0]]
        end = starts[c] + length / v
        assert t[on[-1]] < end + 1e-9 and end - 1e-9 <= t[on[-1] + 1]
        # peak at mid-bump, within half a step (the sample nearest the apex is highest)
        assert t[np.argmax(h)] == pytest.approx(starts[c] + length / (2 * v), abs=dt / 2 + 1e-9)
        # zero everywhere else
        assert np.all(h[: on[0]] == 0) and np.all(h[on[-1] + 1 :] == 0)
        # exact triangle: slope height/(length/2) per metre on the rising flank
        mid = on[0] + (on.size // 4)
        xi = v * t[mid] - (starts[c] * v)
        assert h[mid] == pytest.approx(height * xi / (length / 2), rel=1e-9)
    if not stagger:
        np.testing.assert_array_equal(road.heights[:, 0], road.heights[:, 1])


def test_bump_settings_match_function() -> None:
    s = BumpTest()
    assert s.speed == pytest.approx(20 / 3.6)
    r1 = s.generate(1e-3, WHEELBASE)
    r2 = bump_road(20 / 3.6, 4.0, 1e-3, WHEELBASE)
    np.testing.assert_array_equal(r1.heights, r2.heights)


# ---------------------------------------------------------------------------------------
# RoadProfile
# ---------------------------------------------------------------------------------------
def test_profile_interpolation_and_rate() -> None:
    t = np.array([0.0, 1.0, 3.0])
    h = np.array([[0.0, 1.0, 2.0, 3.0], [1.0, 1.0, 0.0, 3.0], [3.0, 0.0, 0.0, 1.0]])
    p = RoadProfile(time=t, heights=h, speed=2.0, description="hand-made")
    np.testing.assert_allclose(p.at(0.5), [0.5, 1.0, 1.0, 3.0], rtol=1e-15)
    np.testing.assert_allclose(p.at(2.0), [2.0, 0.5, 0.0, 2.0], rtol=1e-15)
    assert p.at([[0.5, 2.0]]).shape == (1, 2, 4)
    np.testing.assert_array_equal(p.at(-1.0), h[0])  # held before the start
    np.testing.assert_array_equal(p.at(5.0), h[-1])  # held after the end
    np.testing.assert_allclose(p.rate(0.5), [1.0, 0.0, -2.0, 0.0], rtol=1e-15)
    np.testing.assert_allclose(p.rate(2.0), [1.0, -0.5, 0.0, -1.0], rtol=1e-15)
    np.testing.assert_array_equal(p.rate(4.0), np.zeros(4))
    # rate is the derivative of at: central difference inside a segment
    e = 1e-6
    np.testing.assert_allclose((p.at(2.0 + e) - p.at(2.0 - e)) / (2 * e), p.rate(2.0), atol=1e-8)
    assert p.duration == 3.0
    with pytest.raises(ValueError):
        p.heights[0, 0] = 1.0  # read-only


@pytest.mark.parametrize(
    ("time", "heights", "speed", "match"),
    [
        ([0.0], np.zeros((1, 4)), 1.0, "at least 2"),
        ([0.0, 0.0], np.zeros((2, 4)), 1.0, "strictly increasing"),
        ([0.0, np.nan], np.zeros((2, 4)), 1.0, "time must be finite"),
        ([0.0, 1.0], np.zeros((2, 3)), 1.0, "shape"),
        ([0.0, 1.0], [[0, 0, 0, np.nan], [0, 0, 0, 0]], 1.0, "corner 4"),
        ([0.0, 1.0], np.zeros((2, 4)), 0.0, "speed"),
    ],
)
def test_profile_validation(time, heights, speed, match) -> None:
    with pytest.raises(ParameterError, match=match):
        RoadProfile(time=np.array(time), heights=np.array(heights), speed=speed)
    p = RoadProfile(time=np.array([0.0, 1.0]), heights=np.zeros((2, 4)), speed=1.0)
    with pytest.raises(ParameterError, match="t must be finite"):
        p.at(np.nan)


# ---------------------------------------------------------------------------------------
# validation of the generators
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"road_class": "Z"}, "road_class must be one of A, B"),
        ({"road_class": "c"}, "road_class"),
        ({"speed": 0.0}, "speed = 0.0 m/s: allowed a finite number > 0 m/s"),
        ({"speed": -3.0}, "speed"),
        ({"speed": float("nan")}, "speed"),
        ({"duration": 0.0}, "duration = 0.0 s: allowed a finite number > 0 s"),
        ({"dt": -1e-3}, "dt = -0.001 s: allowed a finite number > 0 s"),
        ({"dt": 20.0}, "dt must be <= duration"),
        ({"wheelbase": 0.0}, "wheelbase = 0.0 m: allowed a finite number > 0 m"),
        ({"seed": -1}, "seed must be an integer >= 0"),
        ({"seed": 1.5}, "seed"),
        ({"track": "half"}, "coherence must be one of independent, coherent, partial"),
        ({"n_c": 0.0}, "coherence_cutoff = 0.0 1/m: allowed a finite number > 0 1/m"),
    ],
)
def test_iso_road_validation(kwargs, match) -> None:
    args = {"road_class": "C", "speed": 20.0, "duration": 10.0, "dt": 0.01,
            "wheelbase": WHEELBASE}
    args.update(kwargs)
    with pytest.raises(ParameterError, match=match):
        iso8608_road(**args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"height": -0.01}, "height = -0.01 m: allowed a finite number >= 0 m"),
        ({"length": 0.0}, "length = 0.0 m: allowed a finite number > 0 m"),
        ({"start_distance": -1.0}, "start_distance"),
        ({"speed": 0.0}, "speed"),
        ({"duration": -1.0}, "duration"),
        ({"dt": 0.0}, "dt"),
        ({"wheelbase": -2.0}, "wheelbase"),
        ({"stagger": "yes"}, "stagger must be True or False"),
    ],
)
def test_bump_validation(kwargs, match) -> None:
    args = {"speed": 5.0, "duration": 2.0, "dt": 1e-3, "wheelbase": WHEELBASE}
    args.update(kwargs)
    with pytest.raises(ParameterError, match=match):
        bump_road(**args)


# ---------------------------------------------------------------------------------------
# CSV profiles
# ---------------------------------------------------------------------------------------
def test_csv_round_trip(tmp_path) -> None:
    speed, dt = 20.0, 0.005
    d = round(WHEELBASE / (speed * dt))  # 27 samples exactly: L = 27 v dt
    road = iso8608_road("C", speed, 4.0, dt, WHEELBASE, seed=9, track="partial")
    path = tmp_path / "road.csv"
    road.save_csv(path)
    back = load_road_csv(path, speed, 4.0, dt, WHEELBASE)
    # Front wheels on the same sample points: equal to rounding of repr() (exact).
    np.testing.assert_allclose(back.heights[:, :2], road.heights[:, :2], rtol=0, atol=1e-15)
    # Rear wheels: the loader delays the same tracks by L/v (exactly d samples here).
    np.testing.assert_allclose(back.heights[d:, 2:], road.heights[d:, 2:], rtol=0, atol=1e-15)
    # Before the rear reaches the first CSV row, the first height is held.
    np.testing.assert_array_equal(back.heights[:d, 2], np.full(d, road.heights[0, 0]))


def test_csv_single_column_interpolated_and_held(tmp_path) -> None:
    path = tmp_path / "one.csv"
    path.write_text("distance_m,height_m\n0.0,0.0\n1.0,0.02\n3.0,0.0\n")
    road = load_road_csv(path, 2.0, 3.0, 0.25, 1.0)
    # Analytic piecewise-linear profile; front at x = 2 t, rear at x = 2 t - 1.
    def prof(x):
        return np.interp(x, [0.0, 1.0, 3.0], [0.0, 0.02, 0.0])
    t = road.time
    np.testing.assert_allclose(road.heights[:, 0], prof(2 * t), atol=1e-15)
    np.testing.assert_array_equal(road.heights[:, 0], road.heights[:, 1])
    np.testing.assert_allclose(road.heights[:, 2], prof(2 * t - 1.0), atol=1e-15)
    assert road.heights[0, 2] == 0.0 and road.heights[-1, 0] == 0.0  # held ends
    assert road.at(0.25)[0] == pytest.approx(0.01)  # x = 0.5 m: half-way up


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty file"),
        ("0.0,0.0,0.0\n1.0,0.0,0.0\n", r"line 1: header '0\.0, 0\.0, 0\.0' is not allowed"),
        ("distance_m,left_m\n0,0\n1,0\n", "header 'distance_m, left_m' is not allowed"),
        ("distance_m,left_m,rightm\n0,0,0\n1,0,0\n", "rightm"),
        ("distance_m,left_m,right_m\n0,0,0\n1,abc,0\n", r"line 3, column 2 \(left_m\): 'abc'"),
        ("distance_m,left_m,right_m\n0,0,0\n1,0,nan\n", r"line 3, column 3 .*'nan' is not fin"),
        ("distance_m,height_m\n0,0\n2,0\n2,1\n", r"line 4, column 1 .*strictly increasing"),
        ("distance_m,height_m\n0,0\n2,0\n1,1\n", "strictly increasing"),
        ("distance_m,height_m\n0,0\n", "1 data row"),
        ("distance_m,height_m\n0,0\n1,0,3\n", "line 3: 3 cells"),
    ],
)
def test_csv_malformed(tmp_path, text: str, match: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ParameterError, match=match) as info:
        load_road_csv(path, 10.0, 1.0, 0.01, WHEELBASE)
    assert "bad.csv" in str(info.value)


def test_csv_missing_file(tmp_path) -> None:
    path = tmp_path / "nowhere.csv"
    with pytest.raises(ParameterError, match="nowhere.csv.*does not exist"):
        load_road_csv(path, 10.0, 1.0, 0.01, WHEELBASE)


def test_csv_header_case_spaces_bom_comments(tmp_path) -> None:
    path = tmp_path / "excel.csv"
    text = "# measured on track 3\nDistance_m , Left_m, RIGHT_M\n\n0, 0.0, 0.01\n 2 ,0.02,0.03\n"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    road = load_road_csv(path, 1.0, 2.0, 0.5, 1.0)
    # front wheels at x = t: linear between the two rows (analytic)
    np.testing.assert_allclose(road.heights[:, 0], 0.01 * road.time, atol=1e-15)
    np.testing.assert_allclose(road.heights[:, 1], 0.01 + 0.01 * road.time, atol=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cutoff": 0.0}, "cutoff = 0.0 1/m: allowed a finite number > 0 1/m"),
        ({"n0": -0.1}, "n0 = -0.1 1/m: allowed a finite number > 0 1/m"),
        ({"speed": True}, "speed = True .*: allowed a finite number > 0 m/s"),
    ],
)
def test_iso_settings_validation(kwargs, match) -> None:
    with pytest.raises(ParameterError, match=match):
        Iso8608Road(**kwargs)
