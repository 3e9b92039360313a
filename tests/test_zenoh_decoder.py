"""The zenoh-cli `swarm` decoder: every message kind to one line of JSON, MAC verified when a key is
given, garbage to an error line; and through the real `zenoh` command against two running agents."""
from __future__ import annotations

import json
import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from agent_harness import wait_for, write_key
from protocol_strategies import example_messages, messages
from swarm_map_live import AGENTS, BIN, SWARM, LiveSwarm, live_swarm, record_flights, stop_process

from protocol import codec
from protocol.batch import encode_batch
from protocol.models import KIND_OF, Message
from tools.swarm_map.zenoh_decoder import decode, describe

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
KIND_NAMES = {"descriptor", "digest", "sync_request", "status", "global_map", "image"}


def one_json_line(text: str) -> dict[str, object]:
    assert "\n" not in text
    parsed = json.loads(text)
    assert isinstance(parsed, dict)
    return parsed


@pytest.mark.parametrize("message", example_messages(), ids=lambda m: type(m).__name__)
def test_every_kind_decodes_verified_with_the_key(message: Message) -> None:
    payload = codec.encode(message, KEY, swarm="alpha")
    fields = describe("swarm/alpha/whatever", payload, KEY)
    assert fields["verified"] is True and "error" not in fields
    assert fields["kind"] == KIND_OF[type(message)].name.lower()
    assert fields["bytes"] == len(payload) and fields["swarm"] == "alpha"
    assert fields == one_json_line(json.dumps(fields))


@pytest.mark.parametrize("message", example_messages(), ids=lambda m: type(m).__name__)
def test_without_the_key_the_same_content_says_unverified(message: Message) -> None:
    payload = codec.encode(message, KEY, swarm="alpha")
    verified = describe("k", payload, KEY)
    unkeyed = describe("k", payload, None)
    wrong = describe("k", payload, OTHER_KEY)
    assert unkeyed["verified"] is False and wrong["verified"] is False
    assert "no swarm key" in str(unkeyed["mac"]) and "does not match" in str(wrong["mac"])
    content = {k: v for k, v in verified.items() if k != "verified"}
    assert {k: v for k, v in unkeyed.items() if k not in ("verified", "mac")} == content


def test_histograms_and_jpegs_are_summarised_not_dumped() -> None:
    descriptor, image = example_messages()[0], example_messages()[-1]
    histogram = describe("k", codec.encode(descriptor, KEY, swarm="alpha"), KEY)["histogram"]
    jpeg = describe("k", codec.encode(image, KEY, swarm="alpha"), KEY)["jpeg"]
    assert isinstance(histogram, dict) and histogram["bytes"] == 512 and histogram["max"] == 255
    assert isinstance(jpeg, dict) and set(jpeg) == {"bytes", "sha256"}


def test_a_payload_on_the_wrong_key_is_an_error_when_verifying() -> None:
    descriptor = example_messages()[0]  # origin d07, seq 300
    payload = codec.encode(descriptor, KEY, swarm="alpha")
    fields = describe("swarm/alpha/lm/d07/301", payload, KEY)
    assert fields["verified"] is False and str(fields["error"]).startswith("key_mismatch")


def test_a_json_reply_passes_through_unverified() -> None:
    fields = describe("swarm/alpha/status/d01", b'{"kind":"status","agent":"d01"}', KEY)
    assert fields == {"key": "swarm/alpha/status/d01", "bytes": 31, "verified": False, "format": "json",
                      "kind": "status", "agent": "d01"}
    claims = describe("k", b'{"kind":"status","verified":true,"key":"forged","agent":"d01"}', None)
    assert claims["verified"] is False and claims["key"] == "k"
    for not_ours in (b"{not json", b'{"agent":"d01"}', b'{"kind":"nonsense"}', b"[1, 2]", b"\xff" * 40):
        assert "error" in describe("k", not_ours, None) and describe("k", not_ours, KEY)["verified"] is False


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_garbage_is_one_error_line(data: bytes) -> None:
    fields = one_json_line(decode("swarm/alpha/lm/d01/0", data))
    assert fields["verified"] is False and fields["bytes"] == len(data)
    assert ("error" in fields) != ("kind" in fields)


def test_a_batch_is_a_verified_line_per_record_on_its_lm_key_and_a_torn_one_an_error_line() -> None:
    descriptor = example_messages()[0]  # origin d07, seq 300
    records = [(seq, codec.encode(descriptor.model_copy(update={"seq": seq}), KEY, swarm="alpha"))
               for seq in (300, 301)]
    batch = encode_batch(records)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SWARM_KEY_FILE", "")
        lines = [json.loads(line) for line in decode("swarm/alpha/lms/d07/300", batch).split("\n")]
    assert [(line["key"], line["seq"], line["bytes"]) for line in lines] == [
        ("swarm/alpha/lm/d07/300", 300, len(records[0][1])), ("swarm/alpha/lm/d07/301", 301, len(records[1][1]))]
    assert describe("swarm/alpha/lm/d07/301", records[1][1], KEY)["verified"] is True
    torn = one_json_line(decode("swarm/alpha/lms/d07/300", batch[:-9]))
    assert torn["verified"] is False and str(torn["error"]).startswith("malformed: batch")
    misnamed = one_json_line(decode("swarm/alpha/lms/d07/299", batch))
    assert str(misnamed["error"]).startswith("key_mismatch: batch starts at seq 300")


@settings(max_examples=300, deadline=None)
@given(messages, st.data())
def test_mutated_payloads_never_raise(message: Message, data: st.DataObject) -> None:
    payload = bytearray(codec.encode(message, KEY, swarm="alpha"))
    for _ in range(data.draw(st.integers(1, 4))):
        payload[data.draw(st.integers(0, len(payload) - 1))] ^= data.draw(st.integers(1, 255))
    original = codec.encode(message, KEY, swarm="alpha")
    mutated = bytes(payload[:data.draw(st.integers(0, len(payload)))])
    fields = describe("swarm/alpha/status/d01", mutated, KEY)
    assert fields["verified"] is (mutated == original)  # flips can cancel out; any real change fails the MAC
    assert ("error" in fields) != ("kind" in fields)
    json.dumps(fields)


def test_decode_takes_the_key_from_swarm_key_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    key_file = tmp_path / "swarm.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    payload = codec.encode(example_messages()[1], KEY, swarm="alpha")
    monkeypatch.setenv("SWARM_KEY_FILE", str(key_file))
    assert one_json_line(decode("swarm/alpha/digest/d01", payload))["verified"] is True
    readable = tmp_path / "readable.key"
    readable.write_bytes(KEY)
    readable.chmod(0o644)
    monkeypatch.setenv("SWARM_KEY_FILE", str(readable))
    fields = one_json_line(decode("swarm/alpha/digest/d01", payload))
    assert fields["verified"] is False and "chmod 600" in str(fields["key_error"])


# --- through the real `zenoh` command, against two agents replaying recorded flights ------------

@pytest.fixture(scope="module")
def swarm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSwarm]:
    flights = record_flights(tmp_path_factory.getbasetemp() / "swarm_map_flights")
    with live_swarm(tmp_path_factory.mktemp("zenoh_decoder"), flights) as live:
        yield live


def zenoh_command(swarm: LiveSwarm, *argv: str) -> list[str]:
    return [str(BIN / "zenoh"), "--mode", "client", "--connect", swarm.endpoint,
            "--cfg", "scouting/multicast/enabled:false", *argv]


def zenoh_get(swarm: LiveSwarm, selector: str, key_file: Path | None) -> list[dict[str, object]]:
    env = {k: v for k, v in os.environ.items() if k != "SWARM_KEY_FILE"}
    if key_file is not None:
        env["SWARM_KEY_FILE"] = str(key_file)
    done = subprocess.run(zenoh_command(swarm, "get", "-s", selector, "--decoder", "swarm"),
                          capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    return [one_json_line(line) for line in done.stdout.splitlines()]


def test_get_status_of_every_agent_verified(swarm: LiveSwarm) -> None:
    lines = zenoh_get(swarm, f"swarm/{SWARM}/status/*", swarm.key_file)
    assert sorted(str(line["agent"]) for line in lines) == sorted(AGENTS)
    assert all(line["verified"] is True and line["kind"] == "status" for line in lines)


def test_get_map_and_image_verified_and_unverified_without_a_key(swarm: LiveSwarm, tmp_path: Path) -> None:
    [snapshot] = zenoh_get(swarm, f"swarm/{SWARM}/map/d000", swarm.key_file)
    assert snapshot["verified"] is True and snapshot["kind"] == "global_map"
    landmarks = snapshot["landmarks"]
    assert isinstance(landmarks, list) and landmarks
    [image] = zenoh_get(swarm, f"swarm/{SWARM}/img/d000/0", None)
    assert image["verified"] is False and image["kind"] == "image" and image["seq"] == 0
    assert isinstance(image["jpeg"], dict) and int(image["jpeg"]["bytes"]) > 1000
    wrong_key = tmp_path / "wrong.key"
    write_key(wrong_key)
    [wrong] = zenoh_get(swarm, f"swarm/{SWARM}/img/d000/0", wrong_key)
    assert wrong["verified"] is False and "does not match" in str(wrong["mac"])


def test_get_with_format_json_needs_no_key(swarm: LiveSwarm) -> None:
    lines = zenoh_get(swarm, f"swarm/{SWARM}/status/*?format=json", None)
    assert sorted(str(line["agent"]) for line in lines) == sorted(AGENTS)
    assert all(line["format"] == "json" and line["kind"] == "status" for line in lines)


def test_subscribe_shows_landmarks_and_digests_for_a_bounded_time(swarm: LiveSwarm, tmp_path: Path) -> None:
    out = tmp_path / "subscribe.out"
    env = {**os.environ, "SWARM_KEY_FILE": str(swarm.key_file)}
    with out.open("wb") as sink:
        process = subprocess.Popen(
            zenoh_command(swarm, "subscribe", "-k", f"swarm/{SWARM}/lm/**", "-k", f"swarm/{SWARM}/digest/*",
                          "--decoder", "swarm"), stdout=sink, stderr=subprocess.STDOUT, env=env)
    try:
        def kinds() -> set[object]:
            return {json.loads(line).get("kind") for line in out.read_text().splitlines() if line.startswith("{")}
        wait_for(lambda: {"descriptor", "digest"} <= kinds(), 30.0, 0.3)
    finally:
        stop_process(process, signal.SIGINT)
    lines = [one_json_line(line) for line in out.read_text().splitlines()]
    assert {"descriptor", "digest"} <= {line["kind"] for line in lines}, out.read_text()[-2000:]
    for line in lines:
        assert line["verified"] is True and "error" not in line
        if line["kind"] == "descriptor":
            assert line["key"] == f"swarm/{SWARM}/lm/{line['origin']}/{line['seq']}"
            assert isinstance(line["histogram"], dict)
