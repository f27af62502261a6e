"""Contract of ehas.models.road's inputs: the validation of the settings and of a profile,
the shorthand generators, the CSV writer and the CSV parser (docs/testing/mutation.md,
"road-input").

Every refusal is a ParameterError whose whole message is pinned (field, value, rule); the
expectations are the messages and formats the docstrings state, hand-written CSV files
and hand-computed contents, not a second call of the code under test.
"""

from __future__ import annotations

import math
import re
from fractions import Fraction

import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.models.road import (
    PAPER_BUMP,
    BumpTest,
    Iso8608Road,
    RoadProfile,
    bump_road,
    iso8608_road,
    load_road_csv,
    paper_bump_road,
)

WHEELBASE = 2.7
CLASSES = "A, B, C, D, E, F, G, H"


def _exact(message: str) -> str:
    """The whole message, as a regular expression."""
    return "^" + re.escape(message) + "$"


# ---------------------------------------------------------------------------------------
# the random road's settings
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"road_class": "Z"}, f"road_class must be one of {CLASSES}, got 'Z'"),
        ({"road_class": 3}, f"road_class must be one of {CLASSES}, got 3"),
        ({"speed": 0.0}, "speed = 0.0 m/s: allowed a finite number > 0 m/s"),
        ({"duration": -2.0}, "duration = -2.0 s: allowed a finite number > 0 s"),
        ({"seed": -1}, "seed must be an integer >= 0, got -1"),
        ({"seed": True}, "seed must be an integer >= 0, got True"),
        ({"seed": 2.0}, "seed must be an integer >= 0, got 2.0"),
        ({"coherence": "half"},
         "coherence must be one of independent, coherent, partial, got 'half'"),
        ({"coherence_cutoff": 0.0},
         "coherence_cutoff = 0.0 1/m: allowed a finite number > 0 1/m"),
        ({"cutoff": -0.01}, "cutoff = -0.01 1/m: allowed a finite number > 0 1/m"),
        ({"n0": 0.0}, "n0 = 0.0 1/m: allowed a finite number > 0 1/m"),
    ],
)
def test_random_road_settings_name_field_value_and_rule(change, message) -> None:
    with pytest.raises(ParameterError, match=_exact(message)):
        Iso8608Road(**change)


def test_random_road_accepts_the_edges_of_its_rules() -> None:
    # Seed 0 and NumPy integers are seeds; the same integer gives the same road.
    a = Iso8608Road(duration=0.5, seed=0).generate(0.01, WHEELBASE)
    b = Iso8608Road(duration=0.5, seed=np.int64(0)).generate(0.01, WHEELBASE)
    np.testing.assert_array_equal(a.heights, b.heights)
    for name in "ABCDEFGH":
        assert Iso8608Road(road_class=name).road_class == name


def test_iso8608_road_passes_every_argument_to_the_settings() -> None:
    # Every argument away from its default, so that a dropped one changes the road.
    got = iso8608_road("B", 15.0, 1.5, 0.01, 2.4, seed=7, track="partial", n_c=0.05)
    want = Iso8608Road(road_class="B", speed=15.0, duration=1.5, seed=7, coherence="partial",
                       coherence_cutoff=0.05).generate(0.01, 2.4)
    np.testing.assert_array_equal(got.time, want.time)
    np.testing.assert_array_equal(got.heights, want.heights)
    assert got.description == want.description == (
        "ISO 8608 class B road at 15 m/s, partial tracks (n_c = 0.05 1/m), seed 7, "
        "wheelbase 2.4 m")
    assert got.speed == 15.0
    # The defaults of the shorthand: independent tracks, seed 0.
    default = iso8608_road("C", 20.0, 1.0, 0.01, WHEELBASE)
    assert default.description == ("ISO 8608 class C road at 20 m/s, independent tracks, "
                                   "seed 0, wheelbase 2.7 m")


# ---------------------------------------------------------------------------------------
# the bump's settings and shorthands
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"right_height": -0.01}, "right_height = -0.01 m: allowed a finite number >= 0 m"),
        ({"right_offset": "near"},
         "right_offset must be a finite distance in m or None, got 'near'"),
        ({"right_offset": [1.0]},
         "right_offset must be a finite distance in m or None, got [1.0]"),
        ({"right_offset": math.inf},
         "right_offset must be a finite distance in m or None, got inf"),
        ({"right_offset": math.nan},
         "right_offset must be a finite distance in m or None, got nan"),
        ({"right_offset": True},
         "right_offset must be a finite distance in m or None, got True"),
        ({"height": -0.02}, "height = -0.02 m: allowed a finite number >= 0 m"),
        ({"length": 0.0}, "length = 0.0 m: allowed a finite number > 0 m"),
        ({"speed": -1.0}, "speed = -1.0 m/s: allowed a finite number > 0 m/s"),
        ({"start_distance": -0.5},
         "start_distance = -0.5 m: allowed a finite number >= 0 m"),
        ({"stagger": "yes"}, "stagger must be True or False, got 'yes'"),
        ({"stagger": 1}, "stagger must be True or False, got 1"),
        ({"duration": 0.0}, "duration = 0.0 s: allowed a finite number > 0 s"),
    ],
)
def test_bump_settings_name_field_value_and_rule(change, message) -> None:
    with pytest.raises(ParameterError, match=_exact(message)):
        BumpTest(**change)


def test_bump_accepts_the_edges_of_its_rules() -> None:
    # Zero heights, a zero start, a zero or negative offset and NumPy booleans are allowed.
    flat = BumpTest(height=0.0, right_height=0.0, start_distance=0.0, right_offset=0.0,
                    stagger=np.True_, duration=0.1).generate(0.01, WHEELBASE)
    assert np.all(flat.heights == 0.0)
    assert BumpTest(right_offset=-1.5).right_offset == -1.5
    assert BumpTest(right_offset=np.float64(0.5)).right_offset == 0.5


def test_bump_road_passes_every_argument_to_the_settings() -> None:
    got = bump_road(4.0, 1.5, 1e-3, 2.4, height=0.02, length=0.6, start_distance=1.0,
                    stagger=False)
    want = BumpTest(height=0.02, length=0.6, speed=4.0, start_distance=1.0, stagger=False,
                    duration=1.5).generate(1e-3, 2.4)
    np.testing.assert_array_equal(got.time, want.time)
    np.testing.assert_array_equal(got.heights, want.heights)
    assert got.description == ("triangular bump 0.02 m x 0.6 m at 4 m/s, left at 1 m, right "
                               "at 1 m, wheelbase 2.4 m")
    # The front-left apex: x = 4 t = 1.3 m at t = 0.325 s (hand-computed).
    assert got.heights[325, 0] == pytest.approx(0.02, abs=1e-12)
    # The documented defaults: 3 cm x 0.5 m from 2 m, staggered by one wheelbase.
    default = bump_road(5.0, 1.0, 1e-3, 2.0)
    assert default.description == ("triangular bump 0.03 m x 0.5 m at 5 m/s, left at 2 m, "
                                   "right at 4 m, wheelbase 2 m")


def test_paper_bump_road_keeps_the_geometry_and_replaces_speed_and_duration() -> None:
    geometry = BumpTest(height=0.01, right_height=0.025, length=0.4, right_offset=None,
                        speed=99.0, start_distance=1.0, stagger=False, duration=99.0)
    got = paper_bump_road(4.0, 1.2, 1e-3, 2.4, geometry=geometry)
    want = BumpTest(height=0.01, right_height=0.025, length=0.4, speed=4.0,
                    start_distance=1.0, stagger=False, duration=1.2).generate(1e-3, 2.4)
    np.testing.assert_array_equal(got.time, want.time)
    np.testing.assert_array_equal(got.heights, want.heights)
    assert got.speed == 4.0 and got.time[-1] == pytest.approx(1.2)
    assert got.description == ("triangular bump 0.01 m (left) / 0.025 m (right) x 0.4 m at "
                               "4 m/s, left at 1 m, right at 1 m, wheelbase 2.4 m")
    # A staggered geometry without an offset keeps its stagger (right one wheelbase on).
    staggered = BumpTest(height=0.01, stagger=True, start_distance=0.5)
    assert paper_bump_road(4.0, 1.2, 1e-3, 2.4, geometry=staggered).description.endswith(
        "left at 0.5 m, right at 2.9 m, wheelbase 2.4 m")
    # The default geometry is PAPER_BUMP's.
    paper = paper_bump_road(5.0, 1.0, 1e-3, WHEELBASE)
    assert paper.description == (
        f"triangular bump {PAPER_BUMP.height:g} m (left) / {PAPER_BUMP.right_height:g} m "
        f"(right) x {PAPER_BUMP.length:g} m at 5 m/s, left at 2 m, right at 2 m, "
        f"wheelbase 2.7 m")


# ---------------------------------------------------------------------------------------
# the profile container
# ---------------------------------------------------------------------------------------
def _profile(time, heights=None, speed=1.0, **kw) -> RoadProfile:
    time = np.asarray(time, dtype=float)
    heights = np.zeros((time.size, 4)) if heights is None else heights
    return RoadProfile(time=time, heights=heights, speed=speed, **kw)


@pytest.mark.parametrize(
    ("time", "heights", "message"),
    [
        (np.zeros((2, 2)), None,
         "time must be a 1-D array of at least 2 samples, got shape (2, 2)"),
        ([0.0], None, "time must be a 1-D array of at least 2 samples, got shape (1,)"),
        ([0.0, 1.0, math.nan, math.inf], np.zeros((4, 4)),
         "time must be finite, got nan at index 2"),
        ([0.0, 1.0, 3.0, 2.0, 5.0], None,
         "time must be strictly increasing, got 2.0 s at index 3 after 3.0 s"),
        ([0.0, 1.0, 1.0, 2.0], None,
         "time must be strictly increasing, got 1.0 s at index 2 after 1.0 s"),
        ([0.0, 1.0], np.zeros((3, 4)),
         "heights must have shape (2, 4) (samples x corners FL, FR, RL, RR), got (3, 4)"),
        ([0.0, 1.0, 2.0], [[0, 0, 0, 0], [0, 0, math.nan, 0], [math.inf, 0, 0, 0]],
         "heights must be finite, got nan at sample 1, corner 3"),
    ],
)
def test_profile_names_the_bad_sample(time, heights, message) -> None:
    time = np.asarray(time, dtype=float)
    heights = np.zeros((time.reshape(-1).size, 4)) if heights is None else np.array(heights)
    with pytest.raises(ParameterError, match=_exact(message)):
        RoadProfile(time=time, heights=heights, speed=1.0)


def test_profile_speed_and_description_messages() -> None:
    with pytest.raises(ParameterError,
                       match=_exact("speed = 0.0 m/s: allowed a finite number > 0 m/s")):
        _profile([0.0, 1.0], speed=0.0)
    with pytest.raises(ParameterError, match=_exact("description must be a str, got int")):
        _profile([0.0, 1.0], description=5)


def test_profile_stores_read_only_float_copies() -> None:
    time = [0, 1, 2]                                   # integers: stored as floats
    heights = np.arange(12).reshape(3, 4)
    p = RoadProfile(time=time, heights=heights, speed=2, description="hand")
    assert p.time.dtype == np.float64 and p.heights.dtype == np.float64
    np.testing.assert_array_equal(p.time, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(p.heights, heights)
    assert type(p.speed) is float and p.speed == 2.0 and p.description == "hand"
    assert p.duration == 2.0
    heights[0, 0] = 99                                 # the caller's array is not shared
    assert p.heights[0, 0] == 0.0
    for array in (p.time, p.heights):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0
    assert _profile([0.0, 1.0]).description == ""


def test_profile_takes_any_real_times() -> None:
    # Exact rationals are times too: read as floats (heights 0, 2, 4, 6 at t = 0 s and
    # 2, 4, 6, 8 at t = 1 s, so the value at t = 1/2 is 1, 3, 5, 7 and the rate 2, 2, 2, 2).
    p = _profile([0.0, 1.0], heights=[[0.0, 2.0, 4.0, 6.0], [2.0, 4.0, 6.0, 8.0]])
    half = [Fraction(1, 2), Fraction(3, 4)]
    np.testing.assert_array_equal(p.at(half), [[1.0, 3.0, 5.0, 7.0], [1.5, 3.5, 5.5, 7.5]])
    np.testing.assert_array_equal(p.rate(half), np.full((2, 4), 2.0))


@pytest.mark.parametrize("method", ["at", "rate"])
@pytest.mark.parametrize("t", [math.nan, [0.5, math.inf], -math.inf])
def test_profile_refuses_a_non_finite_time(method, t) -> None:
    p = _profile([0.0, 1.0])
    with pytest.raises(ParameterError,
                       match=_exact("t must be finite [s], got a non-finite time")):
        getattr(p, method)(t)


# ---------------------------------------------------------------------------------------
# the CSV writer
# ---------------------------------------------------------------------------------------
def test_save_csv_writes_the_front_tracks_from_the_first_sample(tmp_path) -> None:
    # A record starting at t = 1 s at 2 m/s: distances 0, 1, 2 m; columns FL and FR only.
    heights = [[0.1, 0.2, 9.0, 9.0], [0.25, -0.5, 9.0, 9.0], [1e-17, 3.0, 9.0, 9.0]]
    p = RoadProfile(time=[1.0, 1.5, 2.0], heights=heights, speed=2.0)
    path = tmp_path / "front.csv"
    p.save_csv(path)
    assert path.read_bytes() == (b"distance_m,left_m,right_m\r\n"
                                 b"0.0,0.1,0.2\r\n"
                                 b"1.0,0.25,-0.5\r\n"
                                 b"2.0,1e-17,3.0\r\n")
    p.save_csv(str(path))                              # a str path, overwritten
    assert path.read_text().count("\n") == 4


# ---------------------------------------------------------------------------------------
# the CSV parser
# ---------------------------------------------------------------------------------------
def _load(path, speed=1.0, duration=2.0, dt=0.5, wheelbase=1.0) -> RoadProfile:
    return load_road_csv(path, speed, duration, dt, wheelbase)


def _refused(tmp_path, text: str | bytes, message: str) -> None:
    path = tmp_path / "bad.csv"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    with pytest.raises(ParameterError, match=_exact(message.format(path=path))):
        _load(path)


LAYOUTS = "distance_m, left_m, right_m or distance_m, height_m"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # no header at all: blank lines, lines of empty cells and comments are skipped
        ("\n  \n,,\n# a comment\n   # an indented comment\n",
         "{path}: empty file, expected a header " + LAYOUTS),
        # the header is the first line that is not skipped; its line number is 1-based
        ("# c\n\nx_m,height_m\n0,0\n1,0\n",
         "{path}: line 3: header 'x_m, height_m' is not allowed; expected the header "
         + LAYOUTS),
        ("distance_m,height_m,right_m\n0,0,0\n1,0,0\n",
         "{path}: line 1: header 'distance_m, height_m, right_m' is not allowed; expected "
         "the header " + LAYOUTS),
        ("distance_m,height_m\n",
         "{path}: 0 data row(s), at least 2 are needed to interpolate"),
        ("distance_m,height_m\n# only one\n0,0\n",
         "{path}: 1 data row(s), at least 2 are needed to interpolate"),
        ("distance_m,left_m,right_m\n0,0,0\n1,0\n",
         "{path}: line 3: 2 cells, the header has 3"),
        ("distance_m,height_m\n0,0\n# skip\n1,0,0,0\n",
         "{path}: line 4: 4 cells, the header has 2"),
        # every number rule, named by line, column and column name
        ("distance_m,left_m,right_m\n0,0,0\n1,,0\n",
         "{path}: line 3, column 2 (left_m): '' is not a number"),
        ("distance_m,left_m,right_m\n0,0,0\n1,0,1_0\n",
         "{path}: line 3, column 3 (right_m): '1_0' is not a number"),
        ("distance_m,height_m\n0x10,0\n20,0\n",
         "{path}: line 2, column 1 (distance_m): '0x10' is not a number"),
        ("distance_m,height_m\n0,0\n1,\u0661\n",
         "{path}: line 3, column 2 (height_m): '\u0661' is not a number"),
        # the value as written in the file: a quoted cell keeps its line break ("\r\n")
        (b'distance_m,height_m\n0,0\n1,"0\r\n5"\n',
         "{path}: line 3, column 2 (height_m): '0\\r\\n5' is not a number"),
        # line numbers are the file's lines, also after a quoted cell that spans two
        (b'distance_m,height_m\n0,"0\n"\n1,x\n',
         "{path}: line 4, column 2 (height_m): 'x' is not a number"),
        ("Distance_M,Height_M\n0,0\n1,-Infinity\n",
         "{path}: line 3, column 2 (height_m): '-Infinity' is not finite; NaN and infinity "
         "are not allowed"),
        ("distance_m,height_m\ninf,0\n1,0\n",
         "{path}: line 2, column 1 (distance_m): 'inf' is not finite; NaN and infinity are "
         "not allowed"),
        # the distance: the first step that is not > 0, with its line past the skipped ones
        ("distance_m,height_m\n0,0\n# skip\n2.5,0\n\n1.5,0\n3,0\n",
         "{path}: line 6, column 1 (distance_m): 1.5 m follows 2.5 m; the distance must be "
         "strictly increasing"),
        ("distance_m,height_m\n0,0\n1,0\n2,0\n2,0\n",
         "{path}: line 5, column 1 (distance_m): 2.0 m follows 2.0 m; the distance must be "
         "strictly increasing"),
    ],
)
def test_csv_refusals_name_file_line_column_value_and_rule(tmp_path, text, message) -> None:
    _refused(tmp_path, text, message)


def test_csv_that_cannot_be_read(tmp_path) -> None:
    # Not UTF-8 (a Latin-1 byte): refused with the decoder's reason.
    path = tmp_path / "latin.csv"
    path.write_bytes(b"distance_m,height_m\n0,0\n1,\xe9\n")
    with pytest.raises(ParameterError,
                       match="^" + re.escape(f"road CSV file {str(path)!r} cannot be read: ")
                       + ".*can't decode byte 0xe9"):
        _load(path)
    # A cell beyond the csv module's field size limit: csv.Error, refused the same way.
    path = tmp_path / "huge.csv"
    path.write_text("distance_m,height_m\n0,0\n1," + "1" * 200_000 + "\n")
    with pytest.raises(ParameterError,
                       match="^" + re.escape(f"road CSV file {str(path)!r} cannot be read: ")
                       + ".*field larger than field limit"):
        _load(path)
    # A folder is not a file.
    with pytest.raises(ParameterError, match=_exact(
            f"road CSV file {str(tmp_path)!r} does not exist or is not a file")):
        _load(tmp_path)


def test_csv_accepts_what_its_docstring_allows(tmp_path) -> None:
    # Indented comment, blank and empty-cell lines skipped; padded cells, signs, exponents,
    # a leading dot; exactly two data rows; upper-case header.
    path = tmp_path / "ok.csv"
    path.write_text("  # logged 2026\nDISTANCE_M, LEFT_M , Right_m\n,,\n"
                    " +0 , -.5e-2, 1E-2 \n\n2., 0.01 ,0.03\n")
    road = _load(path)                                  # front at x = t, rear at x = t - 1
    np.testing.assert_array_equal(road.time, [0.0, 0.5, 1.0, 1.5, 2.0])
    # Left track from -0.005 to 0.01 over 2 m, right from 0.01 to 0.03 (hand-computed).
    np.testing.assert_allclose(road.heights[:, 0], -0.005 + 0.0075 * road.time, atol=1e-15)
    np.testing.assert_allclose(road.heights[:, 1], 0.01 + 0.01 * road.time, atol=1e-15)
    rear = np.clip(road.time - 1.0, 0.0, None)          # held before the first sample
    np.testing.assert_allclose(road.heights[:, 2], -0.005 + 0.0075 * rear, atol=1e-15)
    np.testing.assert_allclose(road.heights[:, 3], 0.01 + 0.01 * rear, atol=1e-15)
