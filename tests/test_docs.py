"""docs/ cannot drift from the code: every setting documented with its real default, every report key
explained, every link between the pages resolving."""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml

from msotool import config

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = (
    "README.md",
    "stages.md",
    "settings.md",
    "outputs.md",
    "datasets.md",
    "simulation.md",
    "performance.md",
)
SETTINGS_HEADER = re.compile(r"^\|\s*key\s*\|\s*default\s*\|\s*unit\s*\|\s*meaning\s*\|\s*$")
ROBOT_PLACEHOLDER = "<name>"


def setting_defaults() -> dict[str, Any]:
    """Every leaf key of the Settings tree (dotted) → its default as ``config.to_dict`` gives it.

    A mapping of dataclasses (``robots``) is a key of its own (default ``{}``), and its entries are
    documented once, as ``robots.<name>.…`` with the entry dataclass's defaults.
    """
    out: dict[str, Any] = {}

    def walk(cls: Any, data: dict[str, Any], prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            key, tp = prefix + f.name, hints[f.name]
            if dataclasses.is_dataclass(tp):
                walk(tp, data[f.name], key + ".")
                continue
            out[key] = data[f.name]
            if typing.get_origin(tp) is dict:
                entry: Any = typing.get_args(tp)[1]
                if isinstance(entry, type) and dataclasses.is_dataclass(entry):
                    walk(entry, config.to_dict(entry()), f"{key}.{ROBOT_PLACEHOLDER}.")

    walk(config.Settings, config.to_dict(config.Settings()), "")
    return out


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def documented_settings(text: str) -> list[tuple[str, str, list[str]]]:
    """(key, default text, all cells) of every row of the ``| key | default | unit | meaning |`` tables."""
    rows: list[tuple[str, str, list[str]]] = []
    in_table = False
    for line in text.splitlines():
        if SETTINGS_HEADER.match(line):
            in_table = True
            continue
        if not line.startswith("|"):
            in_table = False
            continue
        if in_table and not set(line) <= set("|-: "):
            cells = _cells(line)
            m = re.fullmatch(r"`([^`]+)`", cells[0])
            assert m, f"settings.md: first cell of a settings row is not a `key`: {line!r}"
            rows.append((m.group(1), cells[1], cells))
    return rows


def parse_default(text: str) -> Any:
    """A default cell (YAML, optionally in backticks) as data."""
    return yaml.safe_load(text.strip().strip("`"))


def same_default(doc: Any, code: Any) -> bool:
    if isinstance(code, bool) or isinstance(doc, bool):
        return type(doc) is type(code) and doc == code
    if isinstance(code, float) and isinstance(doc, (int, float)):
        return float(doc) == code
    return type(doc) is type(code) and doc == code


@pytest.fixture(scope="module")
def settings_md() -> str:
    return (DOCS / "settings.md").read_text(encoding="utf-8")


def test_every_setting_is_documented_with_its_default(settings_md: str) -> None:
    code = setting_defaults()
    assert len(code) > 50 and "merging.layers.smoothing_kernel_cells" in code  # the walk found the tree
    assert "robots.<name>.topics.scan" in code and "robots.<name>.initial_pose" in code
    rows = documented_settings(settings_md)
    keys = [k for k, _, _ in rows]
    duplicates = sorted({k for k in keys if keys.count(k) > 1})
    missing = sorted(set(code) - set(keys))
    stale = sorted(set(keys) - set(code))
    wrong = [
        f"{k}: docs say {d!r}, code has {code[k]!r}"
        for k, d, _ in rows
        if k in code and not same_default(parse_default(d), code[k])
    ]
    assert not missing, f"settings missing from docs/settings.md: {missing}"
    assert not stale, f"docs/settings.md documents settings that do not exist: {stale}"
    assert not duplicates, f"documented twice in docs/settings.md: {duplicates}"
    assert not wrong, "wrong defaults in docs/settings.md:\n" + "\n".join(wrong)


def test_every_settings_row_has_a_unit_and_a_meaning(settings_md: str) -> None:
    rows = documented_settings(settings_md)
    assert rows
    bad = [k for k, _, cells in rows if len(cells) != 4 or not cells[2] or len(cells[3]) < 10]
    assert not bad, f"settings rows without a unit column or a meaning: {bad}"


def test_documented_defaults_are_accepted_by_the_settings_loader(settings_md: str) -> None:
    # the documented values, fed back through --set, must load and give the defaults again
    overrides = [
        f"{k}={d.strip('`')}" for k, d, _ in documented_settings(settings_md) if ROBOT_PLACEHOLDER not in k
    ]
    assert config.load(overrides=overrides) == config.Settings()
    robot = [
        f"{k.replace(ROBOT_PLACEHOLDER, 'tb3_0')}={d.strip('`')}"
        for k, d, _ in documented_settings(settings_md)
        if k.startswith(f"robots.{ROBOT_PLACEHOLDER}.")
    ]
    assert config.load(overrides=robot).robots["tb3_0"] == config.RobotSettings()


def _leaf_paths(data: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    if isinstance(data, dict) and data:
        return [p for k, v in data.items() for p in _leaf_paths(v, (*prefix, str(k)))]
    return [prefix]


def test_every_report_key_is_explained_in_outputs_md() -> None:
    from report_helpers import make_run_result

    from msotool.report import report_dict

    result = make_run_result(with_reference=True, with_truth=True)
    report = report_dict(result)
    text = (DOCS / "outputs.md").read_text(encoding="utf-8")
    prose = re.sub(r"^```.*$", "", text, flags=re.M)  # fences would pair the inline backticks wrongly
    words = {w for span in re.findall(r"`([^`\n]+)`", prose) for w in re.findall(r"[A-Za-z_]\w*", span)}
    dynamic = set(result.robots)  # robot names are the report's data, not its keys
    report.pop("settings")  # the settings tree is settings.md's job (tested above)
    missing = sorted(
        {part for path in _leaf_paths(report) for part in path if part not in dynamic and part not in words}
    )
    assert not missing, f"report.json keys not explained in docs/outputs.md: {missing}"
    # the metrics' encoding, as docs/outputs.md states
    from msotool.metrics import maps

    for name, value in (
        ("free", maps.ENCODE_FREE),
        ("unknown", maps.ENCODE_UNKNOWN),
        ("occupied", maps.ENCODE_OCCUPIED),
    ):
        assert re.search(rf"\|\s*{name}\s*\|\s*{value:g}\s*\|", text), (
            f"outputs.md: encoding of {name} is not {value:g}"
        )


def test_every_stage_setting_group_and_layer_is_explained_in_stages_md() -> None:
    text = (DOCS / "stages.md").read_text(encoding="utf-8")
    for layer in (f.name for f in dataclasses.fields(config.LayerSettings) if f.type in (bool, "bool")):
        assert f"`{layer}`" in text, f"stages.md does not explain the MLIF layer {layer}"
    for eq in range(1, 14):
        cited = re.findall(r"eqs?\. (\d+)(?:–(\d+))?", text)
        covered = {n for a, b in cited for n in range(int(a), int(b or a) + 1)}
        assert eq in covered, f"stages.md never cites the paper's eq. {eq}"


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def test_links_between_the_pages_resolve() -> None:
    anchors: dict[str, set[str]] = {}
    texts: dict[str, str] = {}
    for page in PAGES:
        path = DOCS / page
        assert path.is_file(), f"docs/{page} is missing"
        texts[page] = path.read_text(encoding="utf-8")
        anchors[page] = {github_slug(h) for h in re.findall(r"^#+ (.+)$", texts[page], flags=re.M)}
    broken = []
    for page, text in texts.items():
        for target, anchor in re.findall(r"\]\(([A-Za-z0-9_./-]*\.md)?(?:#([^)]+))?\)", text):
            name = target or page
            if target and not (DOCS / target).resolve().is_file():
                broken.append(f"{page}: {target}")
            elif anchor and name in anchors and anchor not in anchors[name]:
                broken.append(f"{page}: {name}#{anchor}")
    assert not broken, f"broken links in docs/: {broken}"
