"""The daemon's config file (companion.yaml): defaults, path resolution, and every bad input
reported as ``FILE:LINE: FIELD: REASON``, all at once."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from companion.cli import main
from companion.daemon.config import DaemonConfig, SigningConfig, VehicleConfig, load_config
from companion.mission.errors import MissionError

GOOD = """\
vehicles:
  - {name: alpha, url: "udpin:0.0.0.0:14540", flavor: px4}
  - {name: bravo, url: "udpin:0.0.0.0:14541", flavor: ardupilot, system_id: 2}
gcs: "udpout:127.0.0.1:14550"
"""

MINIMAL = """\
vehicles:
  - {name: alpha, url: "udpin:0.0.0.0:14540", flavor: px4}
"""

#: FILE:LINE: FIELD: REASON
LINE_RE = re.compile(r"^(?P<file>.+?):(?P<line>\d+): (?P<field>[^:]+): (?P<reason>.+)$")


def _write(folder: Path, text: str, name: str = "companion.yaml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


def _problems(path) -> list:
    """The parsed lines of the MissionError raised for ``path``: (file, line, field, reason)."""
    with pytest.raises(MissionError) as info:
        load_config(path)
    lines = str(info.value).splitlines()
    assert len(lines) == len(info.value.problems)
    parsed = []
    for text in lines:
        m = LINE_RE.match(text)
        assert m, f"not FILE:LINE: FIELD: REASON: {text!r}"
        assert m["file"] == str(path)
        parsed.append((m["file"], int(m["line"]), m["field"], m["reason"]))
    return parsed


def _only(path, field: str):
    """The single problem of ``path``: it must be on ``field``; returns (line, reason)."""
    problems = _problems(path)
    assert [p[2] for p in problems] == [field], problems
    return problems[0][1], problems[0][3]


# ----------------------------------------------------------------------------- valid configs


def test_minimal_config_gets_every_default(tmp_path):
    path = _write(tmp_path, MINIMAL)
    cfg = load_config(path)
    assert cfg.vehicles == (VehicleConfig("alpha", "udpin:0.0.0.0:14540", "px4", None),)
    assert cfg.vehicles[0].drag_per_s == 0.0
    assert cfg.gcs is None
    assert cfg.system_id == 1
    # every number left out is the dataclass's declared default, as a float
    declared = {f.name: f.default for f in dataclasses.fields(DaemonConfig)}
    numbers = [
        "setpoint_rate_hz",
        "tracking_limit_m",
        "link_timeout_s",
        "hold_then_land_s",
        "health_timeout_s",
        "takeoff_timeout_s",
        "transfer_speed_m_s",
        "arrival_tolerance_m",
    ]
    for name in numbers:
        assert isinstance(getattr(cfg, name), float), name
        assert getattr(cfg, name) == declared[name], name
        assert declared[name] > 0, name
    assert cfg.setpoint_rate_hz == 50.0
    assert cfg.link_timeout_s == 0.5
    assert cfg.signing == SigningConfig(None)
    # default folders are taken from the config file's folder, not the working directory
    assert cfg.mission_dir == tmp_path.resolve() / "missions"
    assert cfg.log_dir == tmp_path.resolve() / "logs"
    assert cfg.source == str(path)


def test_valid_config_round_trips(tmp_path):
    cfg = load_config(_write(tmp_path, GOOD))
    assert cfg.vehicles == (
        VehicleConfig("alpha", "udpin:0.0.0.0:14540", "px4", None),
        VehicleConfig("bravo", "udpin:0.0.0.0:14541", "ardupilot", 2),
    )
    assert cfg.gcs == "udpout:127.0.0.1:14550"
    assert cfg.vehicle("bravo").system_id == 2
    assert cfg.vehicle("alpha").flavor == "px4"
    with pytest.raises(KeyError):
        cfg.vehicle("charlie")


def test_every_setting_is_read(tmp_path):
    text = (
        GOOD
        + """\
mission_dir: m
log_dir: l
system_id: 42
setpoint_rate_hz: 25
tracking_limit_m: 1.5
link_timeout_s: 0.75
hold_then_land_s: 3
health_timeout_s: 30.5
takeoff_timeout_s: 45
transfer_speed_m_s: 2.5
arrival_tolerance_m: 0.1
signing: {key_file: key.bin}
"""
    )
    _key_file(tmp_path / "key.bin")
    cfg = load_config(_write(tmp_path, text))
    base = tmp_path.resolve()
    assert isinstance(cfg, DaemonConfig)
    assert cfg.system_id == 42 and isinstance(cfg.system_id, int)
    values = {
        "setpoint_rate_hz": 25.0,
        "tracking_limit_m": 1.5,
        "link_timeout_s": 0.75,
        "hold_then_land_s": 3.0,
        "health_timeout_s": 30.5,
        "takeoff_timeout_s": 45.0,
        "transfer_speed_m_s": 2.5,
        "arrival_tolerance_m": 0.1,
    }
    for name, expected in values.items():
        got = getattr(cfg, name)
        assert isinstance(got, float), name
        assert got == pytest.approx(expected, abs=0), name
    assert cfg.mission_dir == base / "m"
    assert cfg.log_dir == base / "l"
    assert cfg.signing.key_file == base / "key.bin"
    assert cfg.signing.key == bytes(range(32))


@pytest.mark.parametrize("value", [1, 255])
def test_system_id_bounds_are_inclusive(tmp_path, value):
    cfg = load_config(_write(tmp_path, MINIMAL + f"system_id: {value}\n"))
    assert cfg.system_id == value


@pytest.mark.parametrize("value", [1, 255])
def test_vehicle_system_id_bounds_are_inclusive(tmp_path, value):
    text = f'vehicles:\n  - {{name: a, url: "udpin:0.0.0.0:1", flavor: px4, system_id: {value}}}\n'
    assert load_config(_write(tmp_path, text)).vehicles[0].system_id == value


@pytest.mark.parametrize("rate", [5, 5.0, 200, 123.25])
def test_setpoint_rate_inside_range_is_accepted(tmp_path, rate):
    cfg = load_config(_write(tmp_path, MINIMAL + f"setpoint_rate_hz: {rate}\n"))
    assert cfg.setpoint_rate_hz == float(rate)


def _key_file(path: Path, key: bytes = bytes(range(32))) -> bytes:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(key.hex() + "\n")
    return key


# ----------------------------------------------------------------------------- paths


def test_relative_paths_resolve_against_the_config_folder(tmp_path, monkeypatch):
    folder = tmp_path / "etc" / "companion"
    text = MINIMAL + "mission_dir: missions\nlog_dir: ../logs\nsigning: {key_file: keys/signing.key}\n"
    _write(folder, text)
    _key_file(folder / "keys" / "signing.key")
    elsewhere = tmp_path / "somewhere" / "else"
    elsewhere.mkdir(parents=True)
    monkeypatch.chdir(elsewhere)
    # the config path given relative to the working directory
    relative = Path("..") / ".." / "etc" / "companion" / "companion.yaml"
    cfg = load_config(relative)
    base = folder.resolve()
    assert cfg.mission_dir.is_absolute() and cfg.mission_dir == base / "missions"
    assert cfg.log_dir.resolve() == (tmp_path / "etc" / "logs").resolve()
    assert cfg.signing.key_file == base / "keys" / "signing.key"
    assert cfg.source == str(relative)
    # same answer from the config's own folder, and from an absolute path
    monkeypatch.chdir(folder)
    assert load_config("companion.yaml").mission_dir == base / "missions"
    assert load_config(folder / "companion.yaml").mission_dir == base / "missions"


def test_absolute_paths_are_kept(tmp_path):
    missions = tmp_path / "abs_missions"
    logs = tmp_path / "abs_logs"
    key = tmp_path / "abs.key"
    _key_file(key)
    text = MINIMAL + f"mission_dir: '{missions}'\nlog_dir: '{logs}'\nsigning: {{key_file: '{key}'}}\n"
    cfg = load_config(_write(tmp_path / "cfg", text))
    assert cfg.mission_dir == missions
    assert cfg.log_dir == logs
    assert cfg.signing.key_file == key


# ----------------------------------------------------------------------------- bad input, one at a time


def _vehicle(**overrides) -> str:
    fields = {"name": "alpha", "url": '"udpin:0.0.0.0:14540"', "flavor": "px4"}
    fields.update(overrides)
    return "vehicles:\n  - {" + ", ".join(f"{k}: {v}" for k, v in fields.items()) + "}\n"


def test_unknown_top_level_key(tmp_path):
    line, reason = _only(_write(tmp_path, MINIMAL + "setpoint_rate: 50\n"), "setpoint_rate")
    assert line == 3
    assert "unknown key 'setpoint_rate'" in reason
    assert "setpoint_rate_hz" in reason  # the suggestion


def test_unknown_vehicle_key(tmp_path):
    line, reason = _only(_write(tmp_path, _vehicle(flavour="px4")), "vehicles[0].flavour")
    assert line == 2
    assert "unknown key 'flavour'" in reason


def test_wrong_flavor(tmp_path):
    line, reason = _only(_write(tmp_path, _vehicle(flavor="apm")), "vehicles[0].flavor")
    assert line == 2
    assert reason == "must be one of px4, ardupilot; got the string 'apm'"


def test_missing_flavor(tmp_path):
    text = 'vehicles:\n  - {name: alpha, url: "udpin:0.0.0.0:14540"}\n'
    line, reason = _only(_write(tmp_path, text), "vehicles[0].flavor")
    assert line == 2
    assert reason == "required field is missing"


@pytest.mark.parametrize("value", [0, 300, 256, -1])
def test_vehicle_system_id_out_of_range(tmp_path, value):
    line, reason = _only(_write(tmp_path, _vehicle(system_id=value)), "vehicles[0].system_id")
    assert line == 2
    assert reason == f"{value} must be in [1, 255]"


@pytest.mark.parametrize("value", [0, 300])
def test_daemon_system_id_out_of_range(tmp_path, value):
    line, reason = _only(_write(tmp_path, MINIMAL + f"system_id: {value}\n"), "system_id")
    assert line == 3
    assert reason == f"{value} must be in [1, 255]"


@pytest.mark.parametrize("value", ["1.5", "true", "'1'"])
def test_system_id_must_be_an_integer(tmp_path, value):
    line, reason = _only(_write(tmp_path, MINIMAL + f"system_id: {value}\n"), "system_id")
    assert line == 3
    assert reason.startswith("expected an integer")


@pytest.mark.parametrize("url", ['""', '"   "'])
def test_empty_url(tmp_path, url):
    line, reason = _only(_write(tmp_path, _vehicle(url=url)), "vehicles[0].url")
    assert line == 2
    assert reason == "must not be empty"


def test_null_url(tmp_path):
    line, reason = _only(_write(tmp_path, _vehicle(url="~")), "vehicles[0].url")
    assert line == 2
    assert reason.startswith("empty value")


@pytest.mark.parametrize("rate", [4.999, 0, -50, 200.001, 1000])
def test_setpoint_rate_out_of_range(tmp_path, rate):
    line, reason = _only(_write(tmp_path, MINIMAL + f"setpoint_rate_hz: {rate}\n"), "setpoint_rate_hz")
    assert line == 3
    assert reason == f"{float(rate)!r} must be in [5, 200] Hz"


@pytest.mark.parametrize(
    "field",
    [
        "setpoint_rate_hz",
        "tracking_limit_m",
        "link_timeout_s",
        "hold_then_land_s",
        "health_timeout_s",
        "takeoff_timeout_s",
        "transfer_speed_m_s",
        "arrival_tolerance_m",
    ],
)
def test_nan_is_rejected(tmp_path, field):
    line, reason = _only(_write(tmp_path, MINIMAL + f"{field}: .nan\n"), field)
    assert line == 3
    assert reason == "NaN is not allowed"


@pytest.mark.parametrize("value", [".inf", "-.inf"])
def test_infinity_is_rejected(tmp_path, value):
    line, reason = _only(_write(tmp_path, MINIMAL + f"link_timeout_s: {value}\n"), "link_timeout_s")
    assert line == 3
    assert "not finite" in reason


@pytest.mark.parametrize(
    "field",
    [
        "tracking_limit_m",
        "link_timeout_s",
        "hold_then_land_s",
        "health_timeout_s",
        "takeoff_timeout_s",
        "transfer_speed_m_s",
        "arrival_tolerance_m",
    ],
)
@pytest.mark.parametrize("value", [-1, 0])
def test_negative_or_zero_durations_and_bounds(tmp_path, field, value):
    line, reason = _only(_write(tmp_path, MINIMAL + f"{field}: {value}\n"), field)
    assert line == 3
    assert reason == f"{float(value)!r} must be > 0"


def test_quoted_number_is_text_not_a_number(tmp_path):
    line, reason = _only(_write(tmp_path, MINIMAL + 'link_timeout_s: "0.5"\n'), "link_timeout_s")
    assert line == 3
    assert reason.startswith("expected a number")


def test_empty_file(tmp_path):
    path = _write(tmp_path, "")
    with pytest.raises(MissionError) as info:
        load_config(path)
    # an empty file has no line to point at: FILE: FIELD: REASON
    assert str(info.value) == f"{path}: <document>: the file is empty: a daemon config needs vehicles"


def test_comments_only_file_is_empty(tmp_path):
    path = _write(tmp_path, "# nothing here\n\n")
    with pytest.raises(MissionError) as info:
        load_config(path)
    assert "the file is empty" in str(info.value)


@pytest.mark.parametrize(
    "text,what",
    [("- a\n- b\n", "a list"), ("42\n", "the number 42"), ("just words\n", "the string 'just words'")],
)
def test_not_a_mapping(tmp_path, text, what):
    line, reason = _only(_write(tmp_path, text), "<document>")
    assert line == 1
    assert reason.startswith("a daemon config must be a mapping with keys vehicles, gcs")
    assert reason.endswith(f"got {what}")


def test_missing_vehicles(tmp_path):
    line, reason = _only(_write(tmp_path, 'gcs: "udpout:127.0.0.1:14550"\n'), "vehicles")
    assert line == 1
    assert reason == "required field is missing"


def test_empty_vehicle_list(tmp_path):
    line, reason = _only(_write(tmp_path, "vehicles: []\n"), "vehicles")
    assert line == 1
    assert reason == "must not be empty"


def test_vehicles_not_a_list(tmp_path):
    line, reason = _only(_write(tmp_path, "vehicles: {name: alpha}\n"), "vehicles")
    assert line == 1
    assert reason.startswith("expected a list")


def test_vehicle_entry_not_a_mapping(tmp_path):
    line, reason = _only(_write(tmp_path, MINIMAL + "  - bravo\n"), "vehicles[1]")
    assert line == 3
    assert reason.startswith("expected a mapping with keys name, url, flavor, system_id")


@pytest.mark.parametrize("value", [0, 0.35, 5])
def test_vehicle_drag_inside_range(tmp_path, value):
    assert load_config(_write(tmp_path, _vehicle(drag_per_s=value))).vehicles[0].drag_per_s == float(value)


@pytest.mark.parametrize("value", [-0.1, 5.5, ".nan"])
def test_vehicle_drag_out_of_range(tmp_path, value):
    line, reason = _only(_write(tmp_path, _vehicle(drag_per_s=value)), "vehicles[0].drag_per_s")
    assert line == 2
    assert reason in (f"{value!r} must be in [0, 5] 1/s", "NaN is not allowed")


def test_bad_vehicle_name(tmp_path):
    line, reason = _only(_write(tmp_path, _vehicle(name="'2fast'")), "vehicles[0].name")
    assert line == 2
    assert "not a valid name" in reason


def test_duplicate_vehicle_names(tmp_path):
    text = MINIMAL + '  - {name: alpha, url: "udpin:0.0.0.0:14541", flavor: px4}\n'
    path = _write(tmp_path, text)
    with pytest.raises(MissionError) as info:
        load_config(path)
    message = str(info.value)
    assert "duplicate vehicle name 'alpha'" in message
    assert "vehicles[0]" in message
    # the duplicate is on line 3 of the file, and the message must say so
    line, reason = _only(path, "vehicles[1].name")
    assert line == 3
    assert "duplicate vehicle name 'alpha'" in reason


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(MissionError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: <file>: no such file"


def test_config_path_is_a_directory(tmp_path):
    with pytest.raises(MissionError) as info:
        load_config(tmp_path)
    assert str(info.value).startswith(f"{tmp_path}: <file>: cannot read")


def test_yaml_syntax_error_has_a_line(tmp_path):
    problems = _problems(_write(tmp_path, MINIMAL + "gcs: [unclosed\n"))
    assert len(problems) == 1
    assert problems[0][2] == "<document>"
    assert "YAML syntax error" in problems[0][3]


# ----------------------------------------------------------------------------- all at once

MANY_BAD = """\
vehicles:
  - {name: alpha, url: "", flavor: apm, system_id: 0}
  - {name: bravo, url: "udpin:0.0.0.0:14541", flavor: px4, system_id: 300}
setpoint_rate_hz: 2
link_timeout_s: -1
tracking_limit_m: .nan
colour: red
"""


def test_every_problem_is_reported_at_once(tmp_path):
    problems = _problems(_write(tmp_path, MANY_BAD))
    got = [(line, field) for _, line, field, _ in problems]
    assert got == [
        (2, "vehicles[0].url"),
        (2, "vehicles[0].flavor"),
        (2, "vehicles[0].system_id"),
        (3, "vehicles[1].system_id"),
        (4, "setpoint_rate_hz"),
        (5, "link_timeout_s"),
        (6, "tracking_limit_m"),
        (7, "colour"),
    ]


def test_duplicate_names_are_reported_with_the_other_problems(tmp_path):
    text = MINIMAL + '  - {name: alpha, url: "udpin:0.0.0.0:14541", flavor: px4}\nsetpoint_rate_hz: 500\n'
    problems = _problems(_write(tmp_path, text))
    fields = {p[2] for p in problems}
    assert fields == {"vehicles[1].name", "setpoint_rate_hz"}, problems


# ----------------------------------------------------------------------------- the CLI


def test_cli_daemon_bad_config_exits_2_with_every_line(tmp_path, capsys):
    path = _write(tmp_path, MANY_BAD, "bad.yaml")
    assert main(["daemon", "--config", str(path)]) == 2
    captured = capsys.readouterr()
    err_lines = [line for line in captured.err.splitlines() if line.startswith(str(path))]
    assert len(err_lines) == 8
    for line in err_lines:
        assert LINE_RE.match(line), line
    assert f"{path}:4: setpoint_rate_hz: 2.0 must be in [5, 200] Hz" in err_lines
    assert "Traceback" not in captured.err + captured.out


def test_cli_daemon_missing_config_exits_2(tmp_path, capsys):
    path = tmp_path / "absent.yaml"
    assert main(["daemon", "--config", str(path)]) == 2
    captured = capsys.readouterr()
    assert f"{path}: <file>: no such file" in captured.err
    assert "Traceback" not in captured.err + captured.out


def test_cli_daemon_bad_fly_mission_exits_2(tmp_path, capsys):
    config = _write(tmp_path, MINIMAL)
    mission = _write(tmp_path, "name: x\n", "mission.yaml")
    assert main(["daemon", "--config", str(config), "--fly", str(mission)]) == 2
    captured = capsys.readouterr()
    assert f"{mission}:1: origin: required field is missing" in captured.err
    assert "Traceback" not in captured.err + captured.out


@pytest.mark.parametrize(
    "content, why",
    [
        (None, "cannot read the key file"),
        (b"0123", "holds 4 bytes"),
        (b"zz" * 32, "holds 64 bytes"),
    ],
)
def test_a_bad_signing_key_is_reported_at_its_line(tmp_path, content, why):
    if content is not None:
        (tmp_path / "k.key").write_bytes(content)
    text = MINIMAL + "signing: {key_file: k.key}\n"
    with pytest.raises(MissionError) as info:
        load_config(_write(tmp_path, text))
    line = str(info.value)
    assert "signing.key_file" in line and why in line
    assert ":" + str(text.count("\n")) + ": signing.key_file" in line  # the line it is on


def test_signing_key_as_32_raw_bytes(tmp_path):
    (tmp_path / "raw.key").write_bytes(bytes(range(100, 132)))
    cfg = load_config(_write(tmp_path, MINIMAL + "signing: {key_file: raw.key}\n"))
    assert cfg.signing.key == bytes(range(100, 132))
