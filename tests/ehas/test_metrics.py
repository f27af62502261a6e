"""Tests of ehas.metrics: ISO 2631-1 weighting, weighted RMS, VDV and the ride metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal as sig

from ehas.errors import ParameterError
from ehas.metrics import (
    METRIC_NAMES,
    comfort_band,
    iso2631_filter,
    iso2631_sections,
    iso2631_weighting,
    peak,
    percent_change,
    ride_metrics,
    rms,
    vdv,
    weighted_acceleration,
    weighted_rms,
)

SQRT2 = np.sqrt(2.0)

# docs/theory/equations.md §8 parameter table, typed in again here so the tests do not read
# the module's.
TABLE = {
    "Wk": dict(f1=0.4, f2=100.0, f3=12.5, f4=12.5, q4=0.63, f5=2.37, q5=0.91, f6=3.35, q6=0.91),
    "We": dict(f1=0.4, f2=100.0, f3=1.0, f4=1.0, q4=0.63),
}


def formula(name: str, f: np.ndarray) -> np.ndarray:
    """W(j2πf) evaluated term by term from docs/theory/equations.md §8, in complex arithmetic."""
    c = TABLE[name]
    p = 2j * np.pi * np.asarray(f, dtype=float)
    w = {k: 2.0 * np.pi * v for k, v in c.items() if k.startswith("f")}
    hh = 1.0 / (1.0 + SQRT2 * w["f1"] / p + (w["f1"] / p) ** 2)
    hl = 1.0 / (1.0 + SQRT2 * p / w["f2"] + (p / w["f2"]) ** 2)
    ht = (1.0 + p / w["f3"]) / (1.0 + p / (c["q4"] * w["f4"]) + (p / w["f4"]) ** 2)
    out = hh * hl * ht
    if "f5" in c:
        hs = (1.0 + p / (c["q5"] * w["f5"]) + (p / w["f5"]) ** 2) / (
            1.0 + p / (c["q6"] * w["f6"]) + (p / w["f6"]) ** 2
        ) * (w["f5"] / w["f6"]) ** 2
        out = out * hs
    return out


def zpk_response(z: np.ndarray, p: np.ndarray, k: float, f: np.ndarray) -> np.ndarray:
    """k ∏(s − z) / ∏(s − p) at s = j2πf, evaluated directly."""
    s = 2j * np.pi * np.asarray(f, dtype=float)[:, None]
    return k * np.prod(s - z[None, :], axis=1) / np.prod(s - p[None, :], axis=1)


# --------------------------------------------------------------------------- analogue


@pytest.mark.parametrize("name", ["Wk", "We"])
def test_zpk_matches_product_formula(name: str) -> None:
    z, p, k = iso2631_weighting(name)
    f = np.geomspace(0.01, 1000.0, 400)
    ref = formula(name, f)
    got = zpk_response(z, p, k, f)
    # Both sides are a handful of double-precision products of O(1) factors; 1e-12 leaves
    # about four orders of magnitude above the rounding (~1e-16 per operation).
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    # scipy's own evaluation of the same zpk agrees as well.
    _, h = sig.freqs_zpk(z, p, k, 2.0 * np.pi * f)
    np.testing.assert_allclose(h, ref, rtol=1e-12)


@pytest.mark.parametrize(("name", "nz", "np_"), [("Wk", 5, 8), ("We", 3, 6)])
def test_zpk_structure(name: str, nz: int, np_: int) -> None:
    z, p, k = iso2631_weighting(name)
    assert z.size == nz and p.size == np_
    assert np.all(p.real < 0.0)  # a stable weighting
    assert k > 0.0
    # Two zeros at the origin (the high pass): W(0) = 0.
    assert np.sum(np.abs(z) == 0.0) == 2
    # Complex roots come in conjugate pairs.
    np.testing.assert_allclose(np.sort_complex(p), np.sort_complex(p.conj()), rtol=0, atol=0)


def test_published_reference_values() -> None:
    # Published numbers, not computed here: We = 0.06287 at the ISO 8041 reference frequency
    # 100 rad/s (15.915 Hz), as listed by ZETLAB for its ISO 2631-1 weightings; Wk = 1.054 at
    # the one-third-octave centre 10^0.8 = 6.31 Hz, ISO 8041-1:2017 Annex B Table B.8 (as
    # transcribed in the phonometry project's reference data).  Both are printed to 4
    # significant figures, so allow half a unit in the last printed digit.
    z, p, k = iso2631_weighting("We")
    we = abs(zpk_response(z, p, k, np.array([100.0 / (2.0 * np.pi)]))[0])
    assert abs(we - 0.06287) <= 0.5e-5
    z, p, k = iso2631_weighting("Wk")
    wk = abs(zpk_response(z, p, k, np.array([10.0**0.8]))[0])
    assert abs(wk - 1.054) <= 0.5e-3


def test_wk_shape_facts() -> None:
    z, p, k = iso2631_weighting("Wk")
    f = np.geomspace(0.1, 400.0, 4000)
    mag = np.abs(zpk_response(z, p, k, f))
    f_max = f[np.argmax(mag)]
    assert 4.0 <= f_max <= 8.0
    assert 1.0 <= mag.max() <= 1.06
    # Band-limited: two zeros at 0 (high pass, 0.4 Hz) and three excess poles above 100 Hz.
    at = dict(zip([0.1, 400.0], np.abs(zpk_response(z, p, k, np.array([0.1, 400.0]))),
                  strict=True))
    assert at[0.1] < 0.05 and at[400.0] < 0.01
    # Below the upward step, Wk → (f5/f6)² times the high-pass/transition plateau ≈ 0.5.
    low = abs(zpk_response(z, p, k, np.array([1.0]))[0])
    assert 0.45 < low < 0.5


def test_unknown_weighting_raises() -> None:
    with pytest.raises(ParameterError, match="Wd"):
        iso2631_weighting("Wd")
    with pytest.raises(ParameterError, match="weighting"):
        iso2631_filter("wk", 1000.0)


# --------------------------------------------------------------------------- discrete


def warped_reference(name: str, f: np.ndarray, fs: float) -> np.ndarray:
    """Exact image of the per-section pre-warped bilinear transform.

    The bilinear map with constant K sends the digital frequency ω to the analogue frequency
    K tan(ωT/2); with K = ω0 / tan(ω0 T/2) that is ω0 tan(ωT/2)/tan(ω0 T/2).  Evaluating each
    analogue factor of the product formula there gives the digital response exactly.
    """
    out = np.ones(f.size, dtype=complex)
    x = np.pi * f / fs
    for z, p, k, w0 in iso2631_sections(name):
        wa = w0 * np.tan(x) / np.tan(w0 / (2.0 * fs))
        out *= zpk_response(z, p, k, wa / (2.0 * np.pi))
    return out


@pytest.mark.parametrize("name", ["Wk", "We"])
@pytest.mark.parametrize("fs", [400.0, 1000.0, 10000.0])
def test_sos_is_exact_warped_image(name: str, fs: float) -> None:
    sos = iso2631_filter(name, fs)
    f = np.geomspace(0.05, 0.45 * fs, 500)
    _, hd = sig.sosfreqz(sos, worN=f, fs=fs)
    ref = warped_reference(name, f, fs)
    # Exact in exact arithmetic.  Evaluating the polynomial 1 - 2/z + 1/z² of the double zero
    # at z = 1 (the high pass) near z = 1 cancels: relative error ~ eps / (2πf/fs)², which
    # reaches 2e-7 at 0.05 Hz for fs = 10 kHz; ten times that plus 1e-9 for the other terms.
    rtol = 1e-9 + 10.0 * np.finfo(float).eps / (2.0 * np.pi * f / fs) ** 2
    assert np.all(np.abs(hd - ref) <= rtol * np.abs(ref))


@pytest.mark.parametrize("name", ["Wk", "We"])
@pytest.mark.parametrize(("fs", "frac"), [(1000.0, 0.06), (10000.0, 0.25)])
def test_sos_matches_analogue(name: str, fs: float, frac: float) -> None:
    # Pass band (|W| > 0.01) up to frac*fs.  1 % is our accuracy target for the weighting.
    # Bilinear warping moves a frequency by (πf/fs)²/3 relative: 1.2 % at 60 Hz for 1 kHz,
    # times a log-log slope of |W| below 1 there once H_l is pre-warped at 100 Hz, which is
    # why 0.06 fs is the range that holds at 1 kHz (measured 0.8 %).  The brief's 0.25 fs
    # cannot hold at 1 kHz: at 250 Hz the bilinear map compresses the 100 Hz low pass's
    # roll-off (analogue 318 Hz) and the error is ~40 %; at 10 kHz it holds (measured 0.45 %).
    sos = iso2631_filter(name, fs)
    f = np.geomspace(0.05, frac * fs, 1500)
    _, hd = sig.sosfreqz(sos, worN=f, fs=fs)
    ha = formula(name, f)
    band = np.abs(ha) > 0.01
    rel = np.abs(np.abs(hd[band]) / np.abs(ha[band]) - 1.0)
    assert rel.max() < 0.01


@pytest.mark.parametrize("fs", [399.0, 100.0, 0.0, -1000.0, np.nan, np.inf, "fast"])
def test_filter_rejects_low_or_bad_fs(fs: object) -> None:
    with pytest.raises(ParameterError, match="fs"):
        iso2631_filter("Wk", fs)  # type: ignore[arg-type]


def test_filter_sections() -> None:
    # One second-order section per analogue factor.
    assert iso2631_filter("Wk", 1000.0).shape == (4, 6)
    assert iso2631_filter("We", 1000.0).shape == (3, 6)


# --------------------------------------------------------------------------- sine responses


FS = 1000.0


@pytest.mark.parametrize(("name", "f"), [("Wk", 1.0), ("Wk", 4.0), ("Wk", 8.0), ("Wk", 16.0),
                                         ("We", 0.5), ("We", 2.0), ("We", 8.0)])
def test_sine_weighted_rms_after_transient(name: str, f: float) -> None:
    amp = 1.3
    t = np.arange(int(30 * FS)) / FS
    aw = weighted_acceleration(amp * np.sin(2.0 * np.pi * f * t), FS, name)
    tail = aw[int(10 * FS):]  # 20 s: a whole number of periods for every f above
    got = np.sqrt(np.mean(tail**2))
    # Against the analogue: the discrete filter differs by the bilinear warping.  Up to 16 Hz
    # at fs = 1 kHz the warping moves a frequency by at most (πf/fs)²/3 = 8.4e-4 relative;
    # the gain changes by that times the log-log slope of |W| (-0.77 at 16 Hz), i.e. by at
    # most 6.5e-4, so allow 7e-4 (measured 2.2e-4 at 16 Hz, below 3e-5 at 8 Hz and below).
    expected = amp * abs(formula(name, np.array([f]))[0]) / SQRT2
    assert got == pytest.approx(expected, rel=7e-4)
    # Against the discrete filter's own gain: exact up to the decayed start-up transient
    # (slowest pole decays as exp(-ζω1 t), ζω1 = 1.78 1/s: e^-17.8 ≈ 2e-8 after 10 s).
    _, hd = sig.sosfreqz(iso2631_filter(name, FS), worN=[f], fs=FS)
    assert got == pytest.approx(amp * abs(hd[0]) / SQRT2, rel=1e-6)


def test_weighted_rms_whole_record() -> None:
    amp, f, dur = 0.7, 4.0, 300.0
    t = np.arange(int(dur * FS)) / FS
    got = weighted_rms(amp * np.sin(2.0 * np.pi * f * t), FS, "Wk")
    expected = amp * abs(formula("Wk", np.array([f]))[0]) / SQRT2
    # The whole record includes the start-up transient, which lives ~1/(ζω1) = 0.56 s with an
    # amplitude below the steady one: its energy share is below 0.56/300 ≈ 2e-3, i.e. 1e-3 of
    # the RMS (measured 1.4e-4).
    assert got == pytest.approx(expected, rel=1e-3)


def test_weighted_rms_linear_in_amplitude() -> None:
    rng = np.random.default_rng(20261213)
    x = rng.standard_normal(5000)
    # The weighting is a linear filter: scaling is exact up to rounding.
    assert weighted_rms(3.0 * x, FS, "Wk") == pytest.approx(3.0 * weighted_rms(x, FS, "Wk"),
                                                           rel=1e-12)


# --------------------------------------------------------------------------- VDV, RMS, peak


@pytest.mark.parametrize(("amp", "f", "dur"), [(1.0, 5.0, 2.0), (2.5, 3.0, 7.0), (0.3, 50.0, 1.0)])
def test_vdv_of_sine_unweighted(amp: float, f: float, dur: float) -> None:
    t = np.arange(int(dur * FS)) / FS
    got = vdv(amp * np.sin(2.0 * np.pi * f * t), FS)
    # ∫ sin⁴ over whole periods = 3T/8; the rectangle sum of a trigonometric polynomial of
    # degree 4 sampled at > 8 points per period is exact, so only rounding remains.
    assert got == pytest.approx((3.0 / 8.0) ** 0.25 * amp * dur**0.25, rel=1e-12)


def test_vdv_of_sine_weighted() -> None:
    f, dur = 5.0, 200.0
    t = np.arange(int(dur * FS)) / FS
    got = vdv(np.sin(2.0 * np.pi * f * t), FS, "Wk")
    gain = abs(formula("Wk", np.array([f]))[0])
    # Start-up transient share of ∫a⁴ is below 0.56/200 (see the RMS test), i.e. ~7e-4 of the
    # fourth root; the bilinear deviation at 5 Hz is 1e-5.  Measured 9e-5.
    assert got == pytest.approx((3.0 / 8.0) ** 0.25 * gain * dur**0.25, rel=1e-3)


def test_rms_and_peak() -> None:
    t = np.arange(1000) / FS
    x = -2.0 + 0.0 * t
    x[10] = 5.0
    assert peak(x) == 5.0
    assert peak(-x) == 5.0
    # Mean square: (999·4 + 25)/1000.
    assert rms(x) == pytest.approx(np.sqrt((999 * 4.0 + 25.0) / 1000.0), rel=1e-15)
    s = 3.0 * np.sin(2.0 * np.pi * 5.0 * t)
    assert rms(s) == pytest.approx(3.0 / SQRT2, rel=1e-12)


@pytest.mark.parametrize("bad", [[], [[1.0, 2.0]], [1.0, np.nan], [np.inf]])
def test_signal_validation(bad: list) -> None:
    with pytest.raises(ParameterError, match="signal"):
        rms(bad)
    with pytest.raises(ParameterError, match="signal"):
        vdv(bad, FS)


def test_vdv_rejects_bad_fs() -> None:
    with pytest.raises(ParameterError, match="fs"):
        vdv([1.0, 2.0], 0.0)
    with pytest.raises(ParameterError, match="fs"):
        vdv([1.0, 2.0], 100.0, "Wk")


# --------------------------------------------------------------------------- comfort


@pytest.mark.parametrize(
    ("a_w", "label"),
    [
        (0.0, "not uncomfortable"),
        (0.314, "not uncomfortable"),
        (0.315, "a little uncomfortable"),
        (0.4, "a little uncomfortable"),
        (0.55, "a little uncomfortable / fairly uncomfortable"),
        (0.7, "fairly uncomfortable"),
        (0.9, "fairly uncomfortable / uncomfortable"),
        (1.1, "uncomfortable"),
        (1.3, "uncomfortable / very uncomfortable"),
        (1.8, "very uncomfortable"),
        (2.2, "very uncomfortable / extremely uncomfortable"),
        (3.0, "extremely uncomfortable"),
    ],
)
def test_comfort_band(a_w: float, label: str) -> None:
    # ISO 2631-1 Annex C as listed in docs/theory/equations.md §8.
    assert comfort_band(a_w) == label


@pytest.mark.parametrize("bad", [-0.1, np.nan, np.inf, None])
def test_comfort_band_rejects(bad: object) -> None:
    with pytest.raises(ParameterError, match="a_w"):
        comfort_band(bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- ride_metrics


def synthetic(n: int = 2000, fs: float = 1000.0) -> dict:
    t = np.arange(n) / fs
    w = 2.0 * np.pi * 5.0 * t  # 5 Hz: 10 whole periods, samples hit the crests exactly
    body = np.column_stack([2.0 * np.sin(w), 0.5 * np.cos(w), np.full(n, -0.25)])
    strokes = np.zeros((n, 4))
    strokes[:, 1] = 0.01 * np.sin(w)
    strokes[123, 2] = -0.07
    tyre = np.zeros((n, 4))
    tyre[:, 0] = 1500.0 * np.sin(w)  # ratio 1500/4000 = 0.375
    tyre[500, 3] = -1800.0  # ratio 1800/3000 = 0.6, the largest though not the largest load
    static = np.array([4000.0, 4000.0, 3000.0, 3000.0])
    forces = np.zeros((n, 4))
    forces[:, 2] = 800.0 * np.sin(w)
    forces[77, 0] = -950.0
    return dict(time=t, body_acc=body, strokes=strokes, tyre_loads=tyre,
                static_tyre_loads=static, forces=forces)


def test_ride_metrics_values() -> None:
    d = synthetic()
    margin = np.full((2000, 4), 5e6)
    margin[42, 3] = 1.5e6
    out = ride_metrics(**d, pressure_margin=margin, step_times=[3e-5, 1e-5, 2e-5, 1e-3])
    assert tuple(out)[:len(METRIC_NAMES)] == METRIC_NAMES
    assert tuple(out)[len(METRIC_NAMES):] == ("max_tyre_unload_ratio", "rms_tyre_load_ratio")
    # Sampled sines over whole periods: peak and RMS are exact up to rounding.
    assert out["peak_heave_acc"] == pytest.approx(2.0, rel=1e-12)
    assert out["peak_pitch_acc"] == pytest.approx(0.5, rel=1e-12)
    assert out["peak_roll_acc"] == pytest.approx(0.25, rel=1e-12)
    assert out["rms_heave_acc"] == pytest.approx(2.0 / SQRT2, rel=1e-12)
    assert out["rms_pitch_acc"] == pytest.approx(0.5 / SQRT2, rel=1e-12)
    assert out["rms_roll_acc"] == pytest.approx(0.25, rel=1e-12)
    assert out["iso2631_awz"] == weighted_rms(d["body_acc"][:, 0], 1000.0, "Wk")
    # And it is of the size the analogue gain predicts (2 s record with its start-up
    # transient, so only to 10 %: the transient energy share is up to 0.56 s / 2 s).
    assert out["iso2631_awz"] == pytest.approx(2.0 * abs(formula("Wk", np.array([5.0]))[0])
                                               / SQRT2, rel=0.1)
    assert out["max_stroke"] == pytest.approx(0.07, rel=1e-15)
    assert out["max_tyre_load_ratio"] == pytest.approx(0.6, rel=1e-15)
    # unloading only: corner 4's −1800 N (0.6) beats corner 1's sine trough (0.375)
    assert out["max_tyre_unload_ratio"] == pytest.approx(0.6, rel=1e-15)
    # RMS per corner: corner 1's whole-period sine gives 0.375/√2; corner 4's single
    # −1800 N sample only 0.6/√2000
    assert out["rms_tyre_load_ratio"] == pytest.approx(0.375 / SQRT2, rel=1e-12)
    assert out["max_actuator_force"] == pytest.approx(950.0, rel=1e-15)
    assert out["min_pressure_margin"] == 1.5e6
    assert out["control_step_time_median"] == pytest.approx(2.5e-5, rel=1e-15)


def test_ride_metrics_not_applicable_is_none() -> None:
    out = ride_metrics(**synthetic())
    assert out["min_pressure_margin"] is None
    assert out["control_step_time_median"] is None
    assert all(v is None or np.isfinite(v) for v in out.values())
    text = json.dumps(out)
    assert '"min_pressure_margin": null' in text and "NaN" not in text


@pytest.mark.parametrize(
    "arg", ["time", "body_acc", "strokes", "tyre_loads", "static_tyre_loads", "forces"]
)
def test_ride_metrics_rejects_bad_shape(arg: str) -> None:
    d = synthetic()
    # 1-D time made 2-D (a shorter time would only shift the mismatch to body_acc).
    d[arg] = d[arg][:, None] if arg == "time" else np.asarray(d[arg])[..., :-1]
    with pytest.raises(ParameterError, match=arg):
        ride_metrics(**d)


@pytest.mark.parametrize(
    "arg", ["time", "body_acc", "strokes", "tyre_loads", "static_tyre_loads", "forces",
            "pressure_margin", "step_times"]
)
def test_ride_metrics_rejects_nan(arg: str) -> None:
    d = synthetic()
    d["pressure_margin"] = np.full((2000, 4), 1e6)
    d["step_times"] = np.full(10, 1e-5)
    bad = np.array(d[arg], dtype=float)
    bad.flat[bad.size // 2] = np.nan
    d[arg] = bad
    with pytest.raises(ParameterError, match=arg):
        ride_metrics(**d)


def test_ride_metrics_rejects_bad_values() -> None:
    d = synthetic()
    d["static_tyre_loads"] = np.array([4000.0, 0.0, 3000.0, 3000.0])
    with pytest.raises(ParameterError, match="static_tyre_loads"):
        ride_metrics(**d)
    d = synthetic()
    d["time"] = d["time"].copy()
    d["time"][1000] += 1e-4  # non-uniform
    with pytest.raises(ParameterError, match="time"):
        ride_metrics(**d)
    d = synthetic(n=1000, fs=100.0)  # too slow for the Wk filter
    with pytest.raises(ParameterError, match="time"):
        ride_metrics(**d)
    with pytest.raises(ParameterError, match="step_times"):
        ride_metrics(**synthetic(), step_times=[1e-5, -1e-5])
    with pytest.raises(ParameterError, match="pressure_margin"):
        ride_metrics(**synthetic(), pressure_margin=np.zeros((2000, 3)))


# --------------------------------------------------------------------------- percent_change


def test_percent_change() -> None:
    assert percent_change(80.0, 100.0) == pytest.approx(-20.0, rel=1e-15)
    assert percent_change(0.3, 0.2) == pytest.approx(50.0, rel=1e-12)
    assert percent_change(-1.0, -2.0) == pytest.approx(-50.0, rel=1e-15)
    with pytest.raises(ParameterError, match="reference"):
        percent_change(1.0, 0.0)
    with pytest.raises(ParameterError, match="value"):
        percent_change(None, 1.0)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="reference"):
        percent_change(1.0, np.nan)


def test_unload_ratio_ignores_compression() -> None:
    d = synthetic()
    d["tyre_loads"][900, 2] = 2400.0  # compression 2400/3000 = 0.8: counts in |.| only
    out = ride_metrics(**d)
    assert out["max_tyre_load_ratio"] == pytest.approx(0.8, rel=1e-15)
    assert out["max_tyre_unload_ratio"] == pytest.approx(0.6, rel=1e-15)
