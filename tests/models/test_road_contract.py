"""Contract of ehas.models.road beyond test_road.py: the parts a mutation run found
unchecked (docs/testing/mutation.md, "Models, fractional and fuzzy modules").

Expectations are written from the module's docstrings: the time grid, the PSD formulas,
the exact Ornstein–Uhlenbeck recursion, the interpolant's derivative, the bump geometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.models.road import (
    ISO8608_CLASSES,
    N0,
    N00,
    PAPER_BUMP,
    BumpTest,
    Iso8608Road,
    RoadProfile,
    _ou_track,
    bump_road,
    iso8608_psd,
    iso8608_road,
    load_road_csv,
    ou_coefficients,
    paper_bump_road,
    road_psd,
)

WHEELBASE = 2.7


def test_time_grid_keeps_a_nominal_last_sample_and_allows_two_samples() -> None:
    # 0.3/0.1 = 2.9999999999999996 in floating point: the grid must still end at 0.3 s.
    assert 0.3 / 0.1 < 3.0
    np.testing.assert_allclose(bump_road(5.0, 0.3, 0.1, WHEELBASE).time, [0, 0.1, 0.2, 0.3])
    # dt == duration: the shortest road, two samples.
    np.testing.assert_allclose(bump_road(5.0, 0.02, 0.02, WHEELBASE).time, [0.0, 0.02])
    # k dt for k = 0 .. floor(duration/dt): 0.25 s at 0.1 s ends at 0.2 s.
    np.testing.assert_allclose(bump_road(5.0, 0.25, 0.1, WHEELBASE).time, [0, 0.1, 0.2])
    with pytest.raises(ParameterError, match=r"^dt must be <= duration \(0.01 s\) so that the "
                                             r"road has two samples, got 0.02 s$"):
        bump_road(5.0, 0.01, 0.02, WHEELBASE)


def test_psd_formulas_and_messages() -> None:
    g = ISO8608_CLASSES["C"]
    # G_d(n) = G_d(n0)(n0² + n00²)/(n² + n00²); at n = 0 the plateau (n0² + n00²)/n00².
    assert road_psd(0.0, "C") == pytest.approx(g * (N0**2 + N00**2) / N00**2, rel=1e-14)
    assert road_psd(0.5, "C", n0=0.2, n00=0.05) == pytest.approx(
        g * (0.04 + 0.0025) / (0.25 + 0.0025), rel=1e-14)
    assert iso8608_psd(0.5, "C", n0=0.2) == pytest.approx(g * (0.5 / 0.2) ** -2, rel=1e-14)
    cases = [
        (lambda: iso8608_psd(0.0, "C"), r"^n must hold finite spatial frequencies > 0 1/m$"),
        (lambda: iso8608_psd([1.0, math.nan], "C"), r"^n must hold finite"),
        (lambda: road_psd(-1.0, "C"), r"^n must hold finite spatial frequencies >= 0 1/m$"),
        (lambda: road_psd(math.inf, "C"), r"^n must hold finite"),
        (lambda: iso8608_psd(1.0, "C", n0=0.0), r"^n0 = 0.0 1/m: allowed a finite number > 0 "),
        (lambda: road_psd(1.0, "C", n0=-1.0), r"^n0 = -1.0 1/m: allowed"),
        (lambda: road_psd(1.0, "C", n00=0.0), r"^n00 = 0.0 1/m: allowed a finite number > 0 "),
        (lambda: ou_coefficients(0.0, 1.0), r"^g_n0 = 0.0 m\^3: allowed a finite number > 0 m"),
        (lambda: ou_coefficients(1e-6, -1.0), r"^speed = -1.0 m/s: allowed"),
        (lambda: ou_coefficients(1e-6, 1.0, n0=0.0), r"^n0 = 0.0 1/m: allowed"),
        (lambda: ou_coefficients(1e-6, 1.0, n00=-1.0), r"^n00 = -1.0 1/m: allowed"),
        (lambda: road_psd(1.0, "Z"), r"^road_class must be one of"),
    ]
    for call, message in cases:
        with pytest.raises(ParameterError, match=message):
            call()


def test_ou_coefficients_in_closed_form() -> None:
    # a = 2π n00 v, b = 2π √(½ (n0² + n00²) G v) (docstring of ou_coefficients).
    a, b = ou_coefficients(3e-4, 12.0, n0=0.2, n00=0.03)
    assert a == pytest.approx(2 * math.pi * 0.03 * 12.0, rel=1e-15)
    assert b == pytest.approx(2 * math.pi * math.sqrt(0.5 * (0.04 + 0.0009) * 3e-4 * 12.0),
                              rel=1e-15)


def test_ou_track_is_the_exact_recursion_started_stationary() -> None:
    # x_0 = √(b²/2a) ξ_0, x_{k+1} = e^{−a dt} x_k + σ_d ξ_{k+1},
    # σ_d² = b² (1 − e^{−2a dt})/(2a), with the same normal draws.
    a, b, dt, n = 1.7, 0.3, 0.05, 6
    got = _ou_track(np.random.default_rng(3), n, a, b, dt)
    xi = np.random.default_rng(3).standard_normal(n)
    var = b * b / (2 * a)
    sigma_d = math.sqrt(var * (1 - math.exp(-2 * a * dt)))
    x = [math.sqrt(var) * xi[0]]
    for k in range(1, n):
        x.append(math.exp(-a * dt) * x[-1] + sigma_d * xi[k])
    np.testing.assert_allclose(got, x, rtol=1e-13)


def test_profile_rate_at_the_grid_points() -> None:
    # Piecewise constant on [t_k, t_{k+1}): the slope of the segment that starts at t_k;
    # zero from the last sample on and before the first.
    t = np.array([0.0, 1.0, 3.0])
    h = np.array([[0.0, 1.0, 2.0, 3.0], [1.0, 1.0, 0.0, 3.0], [3.0, 0.0, 0.0, 1.0]])
    p = RoadProfile(time=t, heights=h, speed=2.0)
    np.testing.assert_allclose(p.rate(0.0), [1.0, 0.0, -2.0, 0.0], rtol=1e-15)
    np.testing.assert_allclose(p.rate(1.0), [1.0, -0.5, 0.0, -1.0], rtol=1e-15)
    np.testing.assert_array_equal(p.rate(3.0), np.zeros(4))
    np.testing.assert_array_equal(p.rate(-0.5), np.zeros(4))
    assert p.rate(np.zeros((2, 3))).shape == (2, 3, 4)
    np.testing.assert_array_equal(p.at(3.0), h[-1])
    with pytest.raises(ParameterError, match=r"^t must be finite \[s\], got a non-finite time$"):
        p.rate(np.inf)


def test_random_road_description_names_its_settings() -> None:
    road = iso8608_road("D", 15.0, 1.0, 0.01, WHEELBASE, seed=4, track="partial", n_c=0.02)
    assert road.description == ("ISO 8608 class D road at 15 m/s, partial tracks "
                                "(n_c = 0.02 1/m), seed 4, wheelbase 2.7 m")
    road = Iso8608Road(road_class="B", speed=20.0, duration=1.0, seed=1).generate(0.01, 3.0)
    assert road.description == ("ISO 8608 class B road at 20 m/s, independent tracks, seed 1, "
                                "wheelbase 3 m")


def test_random_road_uses_its_reference_and_cutoff_frequencies() -> None:
    # The same seed with n0 and n00 given: heights scale exactly by b(n0, n00)/b(defaults)
    # while a is unchanged when only n0 moves (the recursion is linear in b).
    base = Iso8608Road(road_class="C", speed=20.0, duration=2.0, seed=5)
    moved = Iso8608Road(road_class="C", speed=20.0, duration=2.0, seed=5, n0=0.2)
    ratio = math.sqrt((0.2**2 + N00**2) / (N0**2 + N00**2))
    np.testing.assert_allclose(moved.generate(0.01, WHEELBASE).heights,
                               ratio * base.generate(0.01, WHEELBASE).heights, rtol=1e-12)
    cut = Iso8608Road(road_class="C", speed=20.0, duration=2.0, seed=5, cutoff=0.02)
    assert not np.allclose(cut.generate(0.01, WHEELBASE).heights,
                           base.generate(0.01, WHEELBASE).heights)


def test_bump_with_its_own_right_track() -> None:
    # Right bump 0.5 m before the left one and 2 cm high; the left one 1 cm at 2 m.
    v, dt = 5.0, 1e-3
    road = BumpTest(height=0.01, right_height=0.02, right_offset=-0.5, length=0.4, speed=v,
                    start_distance=2.0, duration=2.0).generate(dt, WHEELBASE)
    t = road.time
    for corner, start, height in ((0, 2.0, 0.01), (1, 1.5, 0.02),
                                  (2, 2.0 + WHEELBASE, 0.01), (3, 1.5 + WHEELBASE, 0.02)):
        # Exact triangle at every sample: h (1 − |x − (start + L/2)|/(L/2)) clipped at 0.
        x = v * t
        expected = height * np.clip(1 - np.abs(x - (start + 0.2)) / 0.2, 0, None)
        np.testing.assert_allclose(road.heights[:, corner], expected, rtol=0, atol=1e-15)
    assert road.description == ("triangular bump 0.01 m (left) / 0.02 m (right) x 0.4 m at "
                                "5 m/s, left at 2 m, right at 1.5 m, wheelbase 2.7 m")
    same = bump_road(v, 2.0, dt, WHEELBASE, height=0.01, length=0.4, stagger=True)
    assert same.description == ("triangular bump 0.01 m x 0.4 m at 5 m/s, left at 2 m, right at "
                                "4.7 m, wheelbase 2.7 m")


def test_paper_bump_is_side_by_side_with_its_fitted_heights() -> None:
    road = paper_bump_road(20 / 3.6, 3.0, 1e-4, WHEELBASE)
    h = road.heights
    # Side by side: left and right bumps under the same axle at the same times.
    np.testing.assert_array_equal(h[:, 0] > 0, h[:, 1] > 0)
    assert h[:, 0].max() == pytest.approx(0.0131, rel=2e-3)   # a sample within 1e-4 s
    assert h[:, 1].max() == pytest.approx(0.0275, rel=2e-3)   # of the apex: < 0.4 %
    assert PAPER_BUMP.right_offset == 0.0
    with pytest.raises(ParameterError, match=r"^geometry must be a BumpTest, got dict$"):
        paper_bump_road(5.0, 1.0, 1e-3, WHEELBASE, geometry={})


def test_csv_loader_messages_and_description(tmp_path) -> None:
    path = tmp_path / "track.csv"
    path.write_text("distance_m,height_m\n0,0\n10,0.01\n")
    road = load_road_csv(path, 2.0, 1.0, 0.5, 1.0)
    assert road.description == "measured profile track.csv at 2 m/s, wheelbase 1 m"
    assert road.speed == 2.0
    cases = [
        ({"speed": 0.0}, r"^speed = 0.0 m/s: allowed a finite number > 0 m/s$"),
        ({"duration": -1.0}, r"^duration = -1.0 s: allowed a finite number > 0 s$"),
        ({"dt": 0.0}, r"^dt = 0.0 s: allowed a finite number > 0 s$"),
        ({"wheelbase": 0.0}, r"^wheelbase = 0.0 m: allowed a finite number > 0 m$"),
    ]
    for change, message in cases:
        args = {"speed": 2.0, "duration": 1.0, "dt": 0.5, "wheelbase": 1.0} | change
        with pytest.raises(ParameterError, match=message):
            load_road_csv(path, **args)


def test_generators_name_their_sample_step_and_wheelbase() -> None:
    for settings in (Iso8608Road(), BumpTest()):
        with pytest.raises(ParameterError, match=r"^dt = 0.0 s: allowed a finite number > 0 s$"):
            settings.generate(0.0, WHEELBASE)
        with pytest.raises(ParameterError,
                           match=r"^wheelbase = -1.0 m: allowed a finite number > 0 m$"):
            settings.generate(0.01, -1.0)


def test_coherent_tracks_are_one_realisation() -> None:
    road = iso8608_road("C", 20.0, 1.0, 0.01, WHEELBASE, seed=2, track="coherent")
    np.testing.assert_array_equal(road.heights[:, 0], road.heights[:, 1])
    np.testing.assert_array_equal(road.heights[:, 2], road.heights[:, 3])
    assert np.std(road.heights[:, 0]) > 0.0


def test_partial_tracks_pass_a_constant_common_track_unchanged(monkeypatch) -> None:
    # c(0) = 1 and s(0) = 0: a constant common track with zero independent tracks comes
    # out of the FFT mixing unchanged on both sides, whatever the (odd or even) padded
    # length.  The generator's random tracks are replaced for this check only.
    import ehas.models.road as road_module

    calls = []

    def constant_tracks(rng, n, a, b, dt):
        calls.append(n)
        return np.full(n, 0.01) if len(calls) == 1 else np.zeros(n)

    monkeypatch.setattr(road_module, "_ou_track", constant_tracks)
    lengths = set()
    for duration in (1.0, 1.01):                           # padded lengths of both parities
        calls.clear()
        road = iso8608_road("C", 15.0, duration, 0.01, WHEELBASE, track="partial", n_c=0.02)
        assert len(calls) == 3
        lengths.add(calls[0] % 2)
        np.testing.assert_allclose(road.heights, 0.01, rtol=1e-12)
    assert lengths == {0, 1}
