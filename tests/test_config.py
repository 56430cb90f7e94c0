"""Settings: defaults, YAML files, --set overrides, clear errors, a stable hash."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from msotool import config
from msotool.errors import SettingsError


def test_defaults_and_overrides() -> None:
    s = config.load(overrides=["merging.layers.smoothing=false", "transmission.period_s=2", "method=kipm"])
    assert s.merging.layers.smoothing is False
    assert s.merging.layers.voting is True
    assert s.transmission.period_s == 2.0 and isinstance(s.transmission.period_s, float)
    assert s.method == "kipm"


def test_a_run_layers_session_folder_sweep_file_and_set(tmp_path: Path) -> None:
    folder = tmp_path / "session"
    folder.mkdir()
    (folder / "msotool.yaml").write_text("seed: 3\ntransmission: {period_s: 0.5}\nmethod: kipm\n")
    c = tmp_path / "c.yaml"
    c.write_text("transmission: {latency_s: 0.3}\n")
    only_folder = config.for_run([str(folder)])
    assert (only_folder.seed, only_folder.transmission.period_s, only_folder.method) == (3, 0.5, "kipm")
    s = config.for_run([str(folder)], [{"seed": 4}], [str(c)], ["method=uipm"])
    # defaults < the folder's msotool.yaml < layers < -c file < --set
    assert (s.seed, s.transmission.period_s, s.transmission.latency_s, s.method) == (4, 0.5, 0.3, "uipm")
    assert config.for_run([str(tmp_path / "elsewhere.mcap")]) == config.Settings()


def test_a_bad_session_settings_file_is_named(tmp_path: Path) -> None:
    (tmp_path / "msotool.yaml").write_text("transmision: {period_s: 1}\n")
    with pytest.raises(SettingsError) as err:
        config.for_run([str(tmp_path)])
    assert err.value.path == str(tmp_path / "msotool.yaml") and "transmission" in err.value.message


def test_file_then_set_precedence(tmp_path: Path) -> None:
    f = tmp_path / "s.yaml"
    f.write_text("transmission: {period_s: 0.5, latency_s: 0.2}\nrobots: {tb3_1: {number: 0}}\n")
    s = config.load([str(f)], ["transmission.latency_s=0.1"])
    assert s.transmission.period_s == 0.5
    assert s.transmission.latency_s == 0.1
    assert s.robots["tb3_1"].number == 0


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("merging.layers.smothing=false", "did you mean merging.layers.smoothing"),
        ("transmission.topology=mesh", "not one of dsct, static, ideal"),
        ("transmission.period_s=fast", "expected a number"),
        ("merging.layers.voting=3", "expected true or false"),
        ("nonsense", "expected key.path=value"),
    ],
)
def test_bad_settings_say_what_is_wrong(override: str, message: str) -> None:
    with pytest.raises(SettingsError, match=message):
        config.load(overrides=[override])


def test_bad_file_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "s.yaml"
    f.write_text("acquisition: {resolution: 0.05}\n")
    with pytest.raises(SettingsError) as err:
        config.load([str(f)])
    assert err.value.path == str(f)
    assert "did you mean acquisition.resolution_m" in err.value.message


def test_hash_is_stable_and_sensitive() -> None:
    a = config.settings_hash(config.load())
    assert a == config.settings_hash(config.from_dict({}))
    assert a != config.settings_hash(config.load(overrides=["seed=1"]))
    # the hash is of the content, independent of the process (no id()/set ordering in it)
    code = "from msotool import config; print(config.settings_hash(config.load()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == a


def test_round_trip_through_dict() -> None:
    s = config.load(overrides=["robots.tb3_0.initial_pose=[1, 2, 0.5]"])
    assert s.robots["tb3_0"].initial_pose == (1.0, 2.0, 0.5)
    assert config.from_dict(config.to_dict(s)) == s


def test_settings_command_prints_the_resolved_tree_that_run_would_use(tmp_path: Path) -> None:
    import yaml
    from click.testing import CliRunner

    from msotool.cli import main

    (tmp_path / "msotool.yaml").write_text("seed: 3\n")
    c = tmp_path / "c.yaml"
    c.write_text("transmission: {latency_s: 0.3}\n")
    res = CliRunner().invoke(main, ["settings", str(tmp_path), "-c", str(c), "--set", "method=kipm"])
    assert res.exit_code == 0, res.output
    printed = config.from_dict(yaml.safe_load(res.output))
    assert printed == config.for_run([str(tmp_path)], files=[str(c)], overrides=["method=kipm"])
    assert (printed.seed, printed.transmission.latency_s, printed.method) == (3, 0.3, "kipm")
    assert f"settings_hash: {config.settings_hash(printed)}" in res.output


def test_settings_command_refuses_bad_values_with_one_line_and_exit_2() -> None:
    from click.testing import CliRunner

    from msotool.cli import main

    bad = CliRunner().invoke(main, ["settings", "--set", "acquisition.window_m=-3"])
    assert bad.exit_code == 2 and bad.output.count("\n") == 1
    assert "acquisition.window_m: -3.0 is out of range (must be > 0" in bad.output
    word = CliRunner().invoke(main, ["settings", "--set", "acquisition.window_m=big"])
    assert word.exit_code == 2 and "acquisition.window_m: expected a number or auto, got 'big'" in word.output
    typo = CliRunner().invoke(main, ["settings", "--set", "merging.layers.smothing=false"])
    assert typo.exit_code == 2 and "did you mean merging.layers.smoothing?" in typo.output


def test_settings_schema_accepts_the_defaults_and_rejects_what_msotool_rejects() -> None:
    import json

    import jsonschema
    from click.testing import CliRunner

    from msotool.cli import main

    res = CliRunner().invoke(main, ["settings", "--schema"])
    assert res.exit_code == 0
    schema = json.loads(res.output)
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    validator.validate(config.to_dict(config.Settings()))
    validator.validate({"robots": {"tb3_0": {"initial_pose": [1.0, 2.0, 0.5], "number": 2}}})
    for bad in (
        {"acquisition": {"window_m": -3}},
        {"metrics": {"tegm_fraction": 2}},
        {"merging": {"layers": {"smothing": False}}},
        {"method": "slam"},
        {"transmission": {"bandwidth_bps": 0}},
    ):
        assert not validator.is_valid(bad), bad
        with pytest.raises(SettingsError):
            config.from_dict(bad)
    window = schema["properties"]["acquisition"]["properties"]["window_m"]
    assert window["default"] == "auto"
    assert {"type": "number", "exclusiveMinimum": 0.0, "maximum": 1000.0} in window["anyOf"]
    assert {"enum": ["auto"]} in window["anyOf"]
    validator.validate({"acquisition": {"window_m": 12.5}})
    assert not validator.is_valid({"acquisition": {"window_m": "big"}})
