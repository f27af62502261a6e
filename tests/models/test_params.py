"""Tests of ehas.models.params: presets, derived hydraulic constants, TOML loading."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from ehas.errors import ParameterError
from ehas.models.params import (
    DEFAULT_PRESET,
    PRESETS,
    HydraulicParams,
    SuspensionParams,
    VehicleParams,
    describe,
    load_params,
    load_preset,
    params_from_mapping,
)

DATA = Path(__file__).resolve().parents[1] / "data"

# docs/theory/parameters.md table, typed here a second time on purpose (independent of params.py).
SEED_VEHICLE = dict(sprung_mass=1500.0, pitch_inertia=2100.0, roll_inertia=450.0,
                    front_distance=1.4, rear_distance=1.7, track_width=1.5,
                    unsprung_mass=(45.0,) * 4, spring_stiffness=(14000.0,) * 4,
                    damping=(1600.0,) * 4, tyre_stiffness=(240000.0,) * 4)
SEED_HYDRAULICS = dict(piston_area=1.3e-3, supply_pressure=21e6, alpha=4.515e13, beta=1.0,
                       gamma=1.545e9, spool_time_constant=1.0 / 30.0, spool_limit=0.01)
AH_HYDRAULICS = dict(SEED_HYDRAULICS, piston_area=3.35e-4, supply_pressure=10.3425e6)


@pytest.mark.parametrize(("name", "hydraulics"), [("seed", SEED_HYDRAULICS),
                                                  ("alleyne-hedrick", AH_HYDRAULICS)])
def test_presets_have_the_equations_table_values(name: str, hydraulics: dict) -> None:
    p = load_preset(name)
    assert p.name == name
    for key, value in SEED_VEHICLE.items():
        # Exact: the values are decimal literals stored as given.
        assert getattr(p.vehicle, key) == pytest.approx(value, rel=1e-15), key
    for key, value in hydraulics.items():
        assert getattr(p.hydraulics, key) == pytest.approx(value, rel=1e-15), key
    assert p.vehicle.wheelbase == pytest.approx(3.1, rel=1e-15)


def test_seed_derived_quantities() -> None:
    h = load_preset("seed").hydraulics
    # Stall force A_p P_s = 27.3 kN and hydraulic stiffness alpha A_p^2 = 7.6e7 N/m (§2).
    assert h.max_force == pytest.approx(1.3e-3 * 21e6, rel=1e-14)
    assert h.max_force == pytest.approx(27.3e3, rel=1e-3)
    assert h.hydraulic_stiffness == pytest.approx(7.63e7, rel=1e-2)  # §2 quotes 7.6e7


def test_static_tyre_loads_sum_to_the_weight() -> None:
    # Conservation: the four static loads carry the whole weight; the front axle carries
    # the share b / (a + b) of the body (moment balance).
    v = load_preset("seed").vehicle
    loads = v.static_tyre_loads()
    g = 9.80665
    assert sum(loads) == pytest.approx((1500.0 + 4 * 45.0) * g, rel=1e-14)
    assert loads[0] + loads[1] - 2 * 45.0 * g == pytest.approx(1500.0 * g * 1.7 / 3.1, rel=1e-14)


def test_from_physical_gives_alpha_beta_gamma() -> None:
    # The seed's Table 3 beta_e and V_t: 4 * 750e6 / 3.504e-4 = 8.56e12, not 4.515e13.
    c_tp, c_d, w, rho = 2e-13, 0.61, 0.02, 870.0
    h = HydraulicParams.from_physical(bulk_modulus=750e6, total_volume=3.504e-4,
                                      leakage_coefficient=c_tp, discharge_coefficient=c_d,
                                      area_gradient=w, fluid_density=rho)
    alpha = 4 * 750e6 / 3.504e-4
    assert h.alpha == pytest.approx(alpha, rel=1e-14)
    assert h.alpha == pytest.approx(8.56e12, rel=1e-3)
    assert h.alpha / load_preset("seed").hydraulics.alpha == pytest.approx(0.19, abs=0.005)
    assert h.beta == pytest.approx(alpha * c_tp, rel=1e-14)
    assert h.gamma == pytest.approx(alpha * c_d * w / rho**0.5, rel=1e-14)
    # Every other field keeps the seed value, and extra fields pass through.
    assert h.piston_area == load_preset("seed").hydraulics.piston_area
    h2 = HydraulicParams.from_physical(bulk_modulus=750e6, total_volume=3.504e-4,
                                       leakage_coefficient=0.0, discharge_coefficient=c_d,
                                       area_gradient=w, fluid_density=rho, piston_area=2e-3)
    assert h2.piston_area == 2e-3 and h2.beta == 0.0


@pytest.mark.parametrize("field_name", ["bulk_modulus", "total_volume", "fluid_density",
                                        "discharge_coefficient", "area_gradient"])
def test_from_physical_rejects_non_positive(field_name: str) -> None:
    kwargs = dict(bulk_modulus=750e6, total_volume=3.504e-4, leakage_coefficient=0.0,
                  discharge_coefficient=0.6, area_gradient=0.02, fluid_density=870.0)
    kwargs[field_name] = -1.0
    with pytest.raises(ParameterError, match=field_name) as info:
        HydraulicParams.from_physical(**kwargs)
    assert "-1.0" in str(info.value)


def test_from_physical_rejects_negative_leakage() -> None:
    with pytest.raises(ParameterError, match=r"leakage_coefficient.*-1e-12"):
        HydraulicParams.from_physical(bulk_modulus=750e6, total_volume=3.504e-4,
                                      leakage_coefficient=-1e-12, discharge_coefficient=0.6,
                                      area_gradient=0.02, fluid_density=870.0)


def test_valid_toml_changes_only_the_named_fields() -> None:
    p = load_params(DATA / "params_valid.toml")
    base = load_preset("alleyne-hedrick")
    assert isinstance(p, SuspensionParams)
    assert p.name == "params_valid.toml (preset alleyne-hedrick)"
    assert p.vehicle.sprung_mass == 1600.0
    assert p.vehicle.spring_stiffness == (15000.0, 15000.0, 13000.0, 13000.0)
    assert p.hydraulics.supply_pressure == 2.0e7
    changed = {"sprung_mass", "spring_stiffness", "supply_pressure"}
    for part, ref in ((p.vehicle, base.vehicle), (p.hydraulics, base.hydraulics)):
        for f in dataclasses.fields(part):
            if f.name not in changed:
                assert getattr(part, f.name) == getattr(ref, f.name), f.name


def test_empty_toml_is_the_default_preset(tmp_path: Path) -> None:
    path = tmp_path / "empty.toml"
    path.write_text("")
    p = load_params(path)
    default = PRESETS[DEFAULT_PRESET]
    assert p.vehicle == default.vehicle and p.hydraulics == default.hydraulics
    # the default is the seed car with the Alleyne-Hedrick actuator
    assert DEFAULT_PRESET == "alleyne-hedrick" and p.vehicle == PRESETS["seed"].vehicle


BAD_FILES = [
    # (TOML text, fragments the message must contain: the key and the value)
    ("[vehicle]\nmass_of_body = 1500.0\n", ["vehicle.mass_of_body", "1500.0"]),
    ("[hydraulics]\nsupply = 2e7\n", ["hydraulics.supply", "20000000.0"]),
    ("colour = 'red'\n", ["colour"]),
    ("[vehicle]\nsprung_mass = 'heavy'\n", ["sprung_mass", "'heavy'"]),
    ("[vehicle]\nsprung_mass = true\n", ["sprung_mass", "True"]),
    ("[vehicle]\nsprung_mass = -5.0\n", ["sprung_mass", "-5.0"]),
    ("[vehicle]\nspring_stiffness = 0.0\n", ["spring_stiffness", "0.0"]),
    ("[vehicle]\nspring_stiffness = [14000.0, 14000.0, 0.0, 14000.0]\n",
     ["spring_stiffness[2]", "0.0"]),
    ("[vehicle]\ntyre_stiffness = [1.0, 2.0]\n", ["tyre_stiffness", "(1.0, 2.0)"]),
    ("[vehicle]\ntrack_width = 10.0\n", ["track_width", "10.0", "3"]),
    ("[hydraulics]\nsupply_pressure = nan\n", ["supply_pressure", "nan"]),
    ("preset = 'porsche'\n", ["preset", "'porsche'", "seed"]),
    ("preset = 3\n", ["preset", "3"]),
    ("vehicle = 3\n", ["vehicle", "3"]),
    ("[vehicle\nsprung_mass = 1.0\n", ["not valid TOML", "bad.toml"]),
]


@pytest.mark.parametrize(("text", "fragments"), BAD_FILES)
def test_bad_toml_raises_parameter_error_naming_key_and_value(
        tmp_path: Path, text: str, fragments: list[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ParameterError) as info:
        load_params(path)
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))
    assert isinstance(info.value, ValueError)  # ParameterError is a ValueError


def test_missing_file_raises_parameter_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ParameterError, match="nope.toml"):
        load_params(missing)


def test_unknown_preset_raises() -> None:
    with pytest.raises(ParameterError, match=r"'porsche'.*alleyne-hedrick"):
        load_preset("porsche")


def test_direct_construction_validates_and_is_frozen() -> None:
    with pytest.raises(ParameterError, match=r"VehicleParams.front_distance = 0.0"):
        dataclasses.replace(PRESETS["seed"].vehicle, front_distance=0.0)
    with pytest.raises(ParameterError, match=r"HydraulicParams.piston_area.*'big'"):
        dataclasses.replace(PRESETS["seed"].hydraulics, piston_area="big")
    with pytest.raises(dataclasses.FrozenInstanceError):
        PRESETS["seed"].vehicle.sprung_mass = 1.0  # type: ignore[misc]
    # Damping of zero is allowed (the conservative car of the energy test).
    v = dataclasses.replace(PRESETS["seed"].vehicle, damping=0.0)
    assert v.damping == (0.0,) * 4


def test_replace_and_mapping_leave_the_preset_untouched() -> None:
    seed = load_preset("seed")
    p = params_from_mapping({"vehicle": {"track_width": 1.55}}, source="test")
    # no preset key: built on DEFAULT_PRESET, and the name says so
    assert p.vehicle.track_width == 1.55 and p.name == "test (preset alleyne-hedrick)"
    assert p.hydraulics == PRESETS[DEFAULT_PRESET].hydraulics
    assert seed.vehicle.track_width == 1.5
    q = seed.replace(hydraulics={"beta": 0.0})
    assert q.hydraulics.beta == 0.0 and seed.hydraulics.beta == 1.0


def test_describe_lists_every_field_with_unit_and_source() -> None:
    text = describe(load_preset("seed").vehicle)
    lines = text.splitlines()
    assert len(lines) == len(dataclasses.fields(VehicleParams))
    assert "sprung_mass" in lines[0] and "1500.0" in lines[0] and "kg" in lines[0]
    assert "[seed] Table 3" in lines[0]


def test_area_ratio_one_is_the_symmetric_cylinder() -> None:
    # r = 1 (symmetric cylinder) is the case that reduces to the load-pressure form, so it
    # must be accepted; r < 1 would make the rod side the larger area.
    p = load_preset("seed").replace(hydraulics={"area_ratio": 1.0})
    assert p.hydraulics.area_ratio == 1.0
    with pytest.raises(ParameterError, match=r"area_ratio = 0.5"):
        load_preset("seed").replace(hydraulics={"area_ratio": 0.5})
