"""Configuration: TOML file < environment < flags, strict validation, readable errors, rendering."""
from __future__ import annotations

import json
import socket
import tomllib
from pathlib import Path

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from agent_harness import free_port
from drone_agent.runtime.config import (
    AgentConfig,
    ConfigError,
    build_arg_parser,
    config_from_cli,
    load_config,
    overrides_from_args,
    render_config,
    toml_string,
)

MINIMAL = 'agent = { id = "d1", key_file = "/etc/drone-agent/swarm.key" }\n'


def write(tmp_path: Path, text: str | bytes) -> Path:
    path = tmp_path / "agent.toml"
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def error_lines(excinfo: pytest.ExceptionInfo[ConfigError]) -> list[str]:
    return excinfo.value.lines


def test_minimal_file_gets_sensible_defaults(tmp_path: Path) -> None:
    config = load_config(write(tmp_path, MINIMAL))
    assert config.agent.id == "d1" and config.agent.swarm == "default"
    assert config.agent.key_file == Path("/etc/drone-agent/swarm.key")
    assert config.camera.source == 0 and config.camera.intrinsics is None
    assert config.mapping.match_threshold == 0.6 and config.mapping.min_inliers == 4
    assert config.zenoh.mode == "peer" and config.zenoh.multicast_scouting is True


def test_layers_file_then_environment_then_flags(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL + "[camera]\nfps = 5\nsource = '/dev/video1'\n[zenoh]\nmode = 'client'\n")
    environ = {
        "DRONE_AGENT__CAMERA__FPS": "12.5",
        "DRONE_AGENT__ZENOH__MODE": "router",
        "DRONE_AGENT__AGENT__ID": "123",  # a string field keeps digits as text
        "OTHER_VARIABLE": "ignored",
    }
    config = load_config(path, environ, {"zenoh.mode": "peer"})
    assert config.camera.fps == 12.5
    assert config.camera.source == "/dev/video1"
    assert config.zenoh.mode == "peer"
    assert config.agent.id == "123"


def test_environment_values_are_read_by_the_field_type(tmp_path: Path) -> None:
    environ = {
        "DRONE_AGENT__CAMERA__SOURCE": "2",
        "DRONE_AGENT__CAMERA__WIDTH": "640",
        "DRONE_AGENT__CAMERA__INTRINSICS": "{fx = 400, fy = 400.5, cx = 320, cy = 180}",
        "DRONE_AGENT__ZENOH__CONNECT": "tcp/127.0.0.1:7447, tcp/127.0.0.1:7448",
        "DRONE_AGENT__ZENOH__LISTEN": '["tcp/127.0.0.1:7449"]',
        "DRONE_AGENT__ZENOH__MULTICAST_SCOUTING": "off",
        "DRONE_AGENT__ZENOH__OVERRIDES": '{"transport/link/tx/lease": 5000}',
        "DRONE_AGENT__LOGGING__LEVEL": "debug",
    }
    config = load_config(write(tmp_path, MINIMAL), environ)
    assert config.camera.source == 2 and config.camera.width == 640
    assert config.camera.intrinsics is not None and config.camera.intrinsics.fy == 400.5
    assert config.zenoh.connect == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert config.zenoh.listen == ["tcp/127.0.0.1:7449"]
    assert config.zenoh.multicast_scouting is False
    assert config.zenoh.overrides == {"transport/link/tx/lease": 5000}
    assert config.logging.level == "DEBUG"
    unset = load_config(write(tmp_path, MINIMAL + "[camera]\nwidth = 640\n"),
                        {"DRONE_AGENT__CAMERA__WIDTH": ""})
    assert unset.camera.width is None
    rtsp = load_config(write(tmp_path, MINIMAL), {"DRONE_AGENT__CAMERA__SOURCE": "rtsp://10.0.0.2/s"})
    assert rtsp.camera.source == "rtsp://10.0.0.2/s"


def test_every_bad_value_is_one_line_with_field_reason_and_source(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL + "[camera]\nfps = -1\nfsp = 3\n[mapping]\nmodel = '7dof'\n")
    environ = {"DRONE_AGENT__ZENOH__LISTEN": "nonsense", "DRONE_AGENT__CAMERA__SOURCE": "-3"}
    with pytest.raises(ConfigError) as info:
        load_config(path, environ, {"gossip.fetch_timeout_s": "soon"})
    lines = error_lines(info)
    assert len(lines) == 6, lines
    by_field = {line.split(":", 1)[0]: line for line in lines}
    assert "greater than 0" in by_field["camera.fps"] and str(path) in by_field["camera.fps"]
    assert "no such setting" in by_field["camera.fsp"]
    assert "'4dof' or '6dof'" in by_field["mapping.model"]
    assert "DRONE_AGENT__ZENOH__LISTEN" in by_field["zenoh.listen[0]"]
    assert "index must be >= 0" in by_field["camera.source"]
    assert "command line" in by_field["gossip.fetch_timeout_s"]
    assert all("\n" not in line for line in lines)


def test_missing_required_fields_say_how_to_set_them() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, {"DRONE_AGENT__AGENT__ID": "d1"})
    assert error_lines(info) == [
        "agent.key_file: required, but not set "
        "[set it in the file, DRONE_AGENT__AGENT__KEY_FILE or a flag]"
    ]


def test_unknown_environment_variable_is_named() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, {"DRONE_AGENT__CAMRA__FPS": "3", "DRONE_AGENT__AGENT__ID": "d1"})
    assert error_lines(info) == ["DRONE_AGENT__CAMRA__FPS: no such setting 'camra.fps'"]


@pytest.mark.parametrize(
    ("extra", "reason"),
    [
        ("[gossip]\ndigest_min_interval_s = 10\ndigest_max_interval_s = 2\n", "digest_max_interval_s"),
        ("[camera]\nwidth = 640\n[camera.intrinsics]\nfx=1\nfy=1\ncx=700\ncy=1\n", "inside the frame"),
        ("[mapping]\nmodel = '6dof'\nmin_inliers = 2\n", "6dof"),
        ("[camera]\nfps = nan\n", "finite"),
        ("[camera]\nfps = '10'\n", "valid number"),
        ("[zenoh]\nmulticast_scouting = 'yes'\n", "boolean"),
        ("swarm = 'Swarm/One'\n", "invalid id"),
        ("[zenoh.overrides]\n'/' = 1\n", "Zenoh config path"),
    ],
)
def test_cross_field_and_strict_type_rules(tmp_path: Path, extra: str, reason: str) -> None:
    text = "[agent]\nid = 'd1'\nkey_file = '/k'\n" + extra  # extra without a header lands in [agent]
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, text))
    assert len(error_lines(info)) == 1 and reason in error_lines(info)[0], error_lines(info)


def test_unreadable_files_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.toml")
    bad_toml = write(tmp_path, MINIMAL + "[camera\nfps = 3\n")
    with pytest.raises(ConfigError, match=r"agent\.toml: invalid TOML: .*line 2"):
        load_config(bad_toml)
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(write(tmp_path, b"\xff\xfe" + MINIMAL.encode()))


def busy_config() -> AgentConfig:
    return load_config(
        None,
        {
            "DRONE_AGENT__AGENT__ID": "d-7",
            "DRONE_AGENT__AGENT__KEY_FILE": '/keys/"quoted"\\ key',
            "DRONE_AGENT__CAMERA__INTRINSICS": "{fx=400, fy=400, cx=320, cy=180}",
            "DRONE_AGENT__CAMERA__SOURCE": "rtsp://cam/ünïcode\tstream",
            "DRONE_AGENT__ZENOH__OVERRIDES": '{"transport/link/tx/lease": 5000, "a": {"b": [1, 2.5]}}',
            "DRONE_AGENT__ZENOH__CONNECT": "tcp/127.0.0.1:1",
        },
    )


def test_rendered_toml_and_json_load_back_to_the_same_config() -> None:
    config = busy_config()
    assert AgentConfig.model_validate(tomllib.loads(render_config(config))) == config
    as_json = json.loads(render_config(config, "json"))
    assert AgentConfig.model_validate_json(json.dumps(as_json)) == config


@given(st.text())
def test_toml_string_round_trips_any_text(text: str) -> None:
    assert tomllib.loads(f"v = {toml_string(text)}")["v"] == text


def test_flags_map_onto_settings(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL)
    argv = [
        "--config", str(path), "--agent-id", "d9", "--camera", "3", "--listen", "tcp/127.0.0.1:1",
        "--listen", "tcp/127.0.0.1:2", "--no-multicast", "--log-level", "warning",
        "--set", "camera.fps=15", "--set", "mapping.model=6dof", "--print-config", "json",
    ]
    config, args = config_from_cli(argv, {"DRONE_AGENT__AGENT__ID": "from-env"})
    assert args.print_config == "json"
    assert config.agent.id == "d9"
    assert config.camera.source == 3 and config.camera.fps == 15.0
    assert config.zenoh.listen == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert config.zenoh.multicast_scouting is False
    assert config.mapping.model == "6dof" and config.logging.level == "WARNING"


def test_bad_set_flags_are_reported() -> None:
    args = build_arg_parser().parse_args(["--set", "camera.nope=1", "--set", "novalue"])
    with pytest.raises(ConfigError) as info:
        overrides_from_args(args)
    assert len(error_lines(info)) == 2


def test_zenoh_inserts_are_accepted_by_a_real_session(tmp_path: Path) -> None:
    port = free_port()
    config = load_config(
        write(tmp_path, MINIMAL),
        {
            "DRONE_AGENT__ZENOH__LISTEN": f"tcp/127.0.0.1:{port}",
            "DRONE_AGENT__ZENOH__MULTICAST_SCOUTING": "false",
            "DRONE_AGENT__ZENOH__OVERRIDES": '{"scouting/gossip/enabled": false}',
        },
    )
    zenoh_config = zenoh.Config()
    for key, value in config.zenoh.json5_inserts():
        zenoh_config.insert_json5(key, value)
    assert json.loads(zenoh_config.get_json("scouting/multicast/enabled")) is False
    with zenoh.open(zenoh_config) as session:
        assert str(session.zid())
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass  # the session really listens where the configuration said
