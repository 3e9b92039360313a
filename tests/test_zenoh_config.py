"""zenoh_config: plain settings -> zenoh.Config, with a JSON5 file and inline overrides applied last."""
from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh

from agent_harness import free_port
from drone_agent.runtime.zenoh_config import (
    ZenohSettings,
    build_config,
    config_from_inserts,
    loopback_settings,
    parse_override,
)
from drone_agent.runtime.zenoh_inserts import LEAN_TRANSPORT


def _get(config: object, key: str) -> object:
    return json.loads(config.get_json(key))  # type: ignore[attr-defined]


def test_loopback_settings_listen_and_connect_on_127_0_0_1_only_with_multicast_off() -> None:
    config = build_config(loopback_settings(7501, [7502, 7503], mode="client"))
    assert _get(config, "mode") == "client"
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:7501"]
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7502", "tcp/127.0.0.1:7503"]
    assert _get(config, "scouting/multicast/enabled") is False


def test_defaults_keep_zenohs_endpoints_and_multicast_for_a_real_mesh() -> None:
    default_listen = _get(build_config(ZenohSettings(multicast_scouting=False)), "listen/endpoints")
    config = build_config(ZenohSettings())
    assert _get(config, "mode") == "peer"
    assert _get(config, "scouting/multicast/enabled") is True
    assert _get(config, "listen/endpoints") == default_listen


def test_a_json5_file_is_the_base_and_inline_overrides_win(tmp_path: Path) -> None:
    file = tmp_path / "zenoh.json5"
    file.write_text('{ mode: "client", // a comment, as JSON5 allows\n transport: { link: { tx: { lease: 9000 } } } }')
    settings = ZenohSettings(
        mode="peer", multicast_scouting=False, config_file=file,
        overrides=(parse_override("transport/link/tx/lease:4000"),),
    )
    config = build_config(settings)
    assert _get(config, "mode") == "peer"  # the explicit setting is applied over the file
    assert _get(config, "transport/link/tx/lease") == 4000


def test_without_a_file_the_transport_is_lean_and_a_file_keeps_its_own(tmp_path: Path) -> None:
    lean = build_config(ZenohSettings(multicast_scouting=False))
    for key, value in LEAN_TRANSPORT:
        assert _get(lean, key) == json.loads(value)
    assert _get(lean, "transport/link/tx/batch_size") < _get(zenoh.Config(), "transport/link/tx/batch_size")
    file = tmp_path / "zenoh.json5"
    file.write_text('{ transport: { link: { tx: { batch_size: 30000 } }, shared_memory: { enabled: true } } }')
    own = build_config(ZenohSettings(multicast_scouting=False, config_file=file))
    assert _get(own, "transport/link/tx/batch_size") == 30000
    assert _get(own, "transport/shared_memory/enabled") is True


def test_lean_peers_carry_a_message_of_many_batches_and_talk_to_a_default_client() -> None:
    port = free_port()
    big = bytes(range(256)) * 400  # 100 KiB: a dozen 8 KiB batches
    heard: list[bytes] = []
    got = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        heard.append(sample.payload.to_bytes())
        got.set()

    client = zenoh.Config()  # Zenoh's own transport (64 KiB batches), as the zenoh CLI has
    for key, value in (("mode", '"client"'), ("connect/endpoints", f'["tcp/127.0.0.1:{port}"]'),
                       ("scouting/multicast/enabled", "false")):
        client.insert_json5(key, value)
    with zenoh.open(build_config(loopback_settings(port))) as peer, zenoh.open(client) as operator:
        with operator.declare_subscriber("lean/test", on_sample):
            for _ in range(50):  # until the subscription has reached the peer (bounded: 5 s)
                peer.put("lean/test", big)
                if got.wait(0.1):
                    break
    assert heard and heard[0] == big


@pytest.mark.parametrize(
    "inserts, named",
    [
        ([("no/such/key", "1")], "no/such/key"),
        ([("mode", '"martian"')], "mode"),
        ([("scouting/multicast/enabled", "not json")], "scouting/multicast/enabled"),
    ],
)
def test_a_bad_setting_fails_naming_it(inserts: list[tuple[str, str]], named: str) -> None:
    with pytest.raises(ValueError, match=named):
        config_from_inserts(inserts)


def test_a_missing_or_broken_file_fails_naming_it(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="absent.json5"):
        build_config(ZenohSettings(config_file=tmp_path / "absent.json5"))
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ValueError, match="broken.json5"):
        build_config(ZenohSettings(config_file=broken))


def test_parse_override_takes_key_colon_json5_value() -> None:
    assert parse_override("scouting/multicast/enabled:false") == ("scouting/multicast/enabled", "false")
    assert parse_override('connect/endpoints:["tcp/127.0.0.1:7447"]') == (
        "connect/endpoints", '["tcp/127.0.0.1:7447"]',
    )
    for bad in ("no-colon", ":1", "key:", "/:1"):
        with pytest.raises(ValueError):
            parse_override(bad)
