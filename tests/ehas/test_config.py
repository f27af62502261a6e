"""The one configuration reader (ehas.config) and its strict input, through the CLI.

Each refused input must exit 2 with exactly one line on stderr that names the field (or
the file) and what is allowed, and no traceback.  The accepted forms (top-level parameter
tables, a ``[params]`` table, ``[check]``) are read into the same objects.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from ehas.cli import main
from ehas.config import CheckSettings, Configuration, load_config
from ehas.errors import ParameterError
from ehas.sweep.config import load_sweep_config

DATA = Path(__file__).resolve().parents[1] / "data"


def _refused(capsys, argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.mark.parametrize("text, needles", [
    ("[study]\nbump_speed_kmh = true\n", ("bump_speed_kmh = true", "allowed")),
    ('[study]\nseed = "abc"\n', ("study.seed", "'abc'", "integer")),
    ("[study]\nseed = 1.5\n", ("study.seed", "integer")),
    ("[vehicle]\nsprung_mass = 1" + "0" * 299 + "\n", ("vehicle.sprung_mass", "300 digits",
                                                        "2**53")),
    ("[study]\nscenarios = []\n", ("study.scenarios", "non-empty")),
    ("[study]\ncontrollers = []\n", ("study.controllers", "non-empty")),
    ('[study]\ncontrollers = ["lqr", 3]\n', ("study.controllers[1]", "3")),
    ("[study]\niso_duration = 1e300\n", ("study.iso_duration", "3600")),
    ("[study]\nprocesses = true\n", ("study.processes", "integer")),
])
def test_strict_study_and_parameter_values_exit_2(tmp_path, capsys, text, needles) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    _refused(capsys, ["compare", "--config", str(cfg), "--out", str(tmp_path / "o")],
             "bad.toml", *needles)


@pytest.mark.parametrize("text, needles", [
    ("[design]\nhorizon = 1e300\n", ("design.horizon", "100 s")),
    ("[design]\nhorizon = true\n", ("design.horizon = true",)),
    ("[design]\ncontrol_order = 1000\n", ("design.control_order", "[0, 5]")),
    ("[design]\ncontrol_order = 1" + "0" * 299 + "\n", ("control_order", "300 digits")),
    ("[design]\nrelative_degrees = 1000\n", ("design.relative_degrees", "[0, 20]")),
    ("[check]\nn_samples = true\n", ("check.n_samples", "integer")),
    ("[check]\nseed = -1\n", ("check.seed", "[0,")),
    ("[check]\nwarp = 1\n", ("check.warp", "allowed keys")),
    ('[check]\ncontroller = "no_such_module_xyz:build"\n', ("check.controller",
                                                            "no_such_module_xyz")),
])
def test_strict_design_and_check_values_exit_2(tmp_path, capsys, text, needles) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    _refused(capsys, ["check", "--quick", "--config", str(cfg)], "bad.toml", *needles)


def test_non_utf8_config_names_the_file(tmp_path, capsys) -> None:
    cfg = tmp_path / "latin1.toml"
    cfg.write_bytes('[vehicle]\n# Fahrzeug: Gewicht in kg, Stoßdämpfer\n'.encode("latin-1"))
    for command in (["compare"], ["check", "--quick"],
                    ["simulate", "--controller", "lqr", "--scenario", "bump"]):
        _refused(capsys, [*command, "--config", str(cfg)], "latin1.toml", "UTF-8")


def test_cli_numbers_are_range_checked(capsys) -> None:
    base = ["simulate", "--controller", "passive", "--scenario", "bump"]
    _refused(capsys, [*base, "--speed", "1e9"], "--speed", "250")
    _refused(capsys, [*base, "--duration", "1e300"], "--duration", "3600")
    _refused(capsys, [*base, "--seed", "-4"], "--seed", "[0,")
    _refused(capsys, ["compare", "--bump-duration", "0"], "bump_duration", "0")


def test_simulate_honours_the_config_seed(tmp_path, capsys) -> None:
    def rms(*extra: str) -> float:
        argv = ["simulate", "--controller", "passive", "--scenario", "iso-C", "--duration",
                "0.5", "--json", *extra]
        assert main(argv) == 0
        return json.loads(capsys.readouterr().out)["metrics"]["rms_heave_acc"]

    cfg = tmp_path / "seed.toml"
    cfg.write_text("[study]\nseed = 3\n")
    from_config = rms("--config", str(cfg))
    # independent: the same seed given on the command line, and another seed
    assert from_config == rms("--seed", "3")
    assert from_config != rms("--seed", "0")
    assert rms("--config", str(cfg), "--seed", "0") == rms()  # the flag wins over the file


def test_params_table_equals_top_level_tables(tmp_path) -> None:
    top = tmp_path / "top.toml"
    top.write_text((DATA / "params_valid.toml").read_text())
    nested = tmp_path / "nested.toml"
    nested.write_text('[params]\npreset = "alleyne-hedrick"\n[params.vehicle]\n'
                      "sprung_mass = 1600.0\n"
                      "spring_stiffness = [15000.0, 15000.0, 13000.0, 13000.0]\n"
                      "[params.hydraulics]\nsupply_pressure = 2.0e7\n")
    a, b = load_config(top).params, load_config(nested).params
    assert a.vehicle == b.vehicle and a.hydraulics == b.hydraulics
    assert a.vehicle.sprung_mass == 1600.0
    both = tmp_path / "both.toml"
    both.write_text('preset = "seed"\n[params]\npreset = "seed"\n')
    with pytest.raises(ParameterError, match="both in"):
        load_config(both)


def test_check_table_sets_the_settings(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[check]\nn_samples = 123\nranges = [0.1, 0.1, 0.1, 0.1]\n")
    conf = load_config(cfg)
    assert conf.check_settings().n_samples == 123
    assert conf.check_settings(quick=True).n_samples == 123  # the file wins over quick
    assert conf.check_settings(quick=True).lmi_tol == CheckSettings.quick().lmi_tol
    assert conf.check_settings().ranges == (0.1, 0.1, 0.1, 0.1)
    assert Configuration().check_settings() == CheckSettings()


@pytest.mark.parametrize("file", ["params_valid.toml", "seed_actuator.toml",
                                  "bad_design_rho5.toml", "bad_design_short_horizon.toml",
                                  "bad_design_singular.toml"])
def test_shipped_files_still_read(file: str) -> None:
    conf = load_config(DATA / file)
    assert conf.source.endswith(file)


def test_every_toml_example_of_the_docs_reads(tmp_path) -> None:
    # the README's and docs' configuration examples are what users copy first
    root = Path(__file__).resolve().parents[2]
    pages = [root / "README.md", *sorted((root / "docs").rglob("*.md"))]
    blocks = [block for page in pages if page.exists()
              for block in page.read_text(encoding="utf-8").split("```toml\n")[1:]]
    assert blocks, "no TOML example found"
    (tmp_path / "my_designs.py").write_text(
        "def state_feedback(config, plant):\n    return None\n")
    sys.path.insert(0, str(tmp_path))
    try:
        for i, block in enumerate(blocks):
            cfg = tmp_path / f"example{i}.toml"
            text = block.split("```", 1)[0]
            cfg.write_text(text, encoding="utf-8")
            if "[sweep" in text or "[pareto" in text:
                # ehas montecarlo / ehas pareto read their tables, then the rest as above
                load_sweep_config(cfg)
            else:
                load_config(cfg)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("my_designs", None)
