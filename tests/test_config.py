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
