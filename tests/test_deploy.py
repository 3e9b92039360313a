"""deploy/: the unit passes systemd-analyze, the example config validates, install.sh dry-runs."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

from drone_agent.runtime.config import AgentConfig, load_config

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
UNIT = DEPLOY / "drone-agent.service"
INSTALL = DEPLOY / "install.sh"
EXAMPLE = DEPLOY / "agent.toml"
EXEC_PATH = "/opt/drone-agent/venv/bin/drone-agent"


def unit_directives() -> list[tuple[str, str, str]]:
    """(section, key, value) for every line of the unit, repeated keys kept (DeviceAllow, ...)."""
    section, found = "", []
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        found.append((section, key, value))
    return found


def values(key: str) -> list[str]:
    return [value for _, k, value in unit_directives() if k == key]


def test_unit_runs_unprivileged_notify_service_with_its_devices() -> None:
    assert values("Type") == ["notify"]
    assert values("User") == ["drone-agent"] and values("DynamicUser") == ["no"]
    assert values("SupplementaryGroups") == ["video dialout"]
    assert values("ExecStart") == [f"{EXEC_PATH} --config /etc/drone-agent/agent.toml"]
    assert values("Restart") == ["on-failure"] and values("StateDirectory") == ["drone-agent"]
    assert re.fullmatch(r"\d+s", values("WatchdogSec")[0])
    for key, value in [("ProtectSystem", "strict"), ("ProtectHome", "yes"), ("PrivateTmp", "yes"),
                       ("NoNewPrivileges", "yes"), ("DevicePolicy", "closed")]:
        assert values(key) == [value], key
    assert values("RestrictAddressFamilies") == ["AF_INET AF_INET6 AF_UNIX AF_NETLINK"]
    allowed = values("DeviceAllow")
    assert "char-video4linux rw" in allowed and "char-ttyACM rw" in allowed
    assert "char-ttyUSB rw" in allowed
    assert not values("PrivateDevices") and not values("PrivateNetwork")


@pytest.fixture()
def verifiable_unit(tmp_path: Path) -> Path:
    """The unit with ExecStart pointed at a stub executable: verify checks that the binary exists."""
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed (apt-get install -y systemd)")
    stub = tmp_path / "drone-agent"
    stub.write_text("#!/bin/sh\n")
    stub.chmod(0o755)
    text = UNIT.read_text()
    assert text.count(EXEC_PATH) == 1
    copy = tmp_path / "drone-agent.service"
    copy.write_text(text.replace(EXEC_PATH, str(stub)))
    return copy


def analyze(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["systemd-analyze", *args], capture_output=True, text=True, timeout=60)


def test_unit_passes_systemd_analyze_verify(verifiable_unit: Path) -> None:
    result = analyze("verify", "--man=no", str(verifiable_unit))
    assert result.returncode == 0 and result.stderr == "" and result.stdout == "", result


def test_verify_would_notice_a_typo(verifiable_unit: Path) -> None:
    """verify exits 0 on unknown keys: the check above is only useful because stderr must be empty."""
    verifiable_unit.write_text(verifiable_unit.read_text().replace("ProtectSystem=", "ProtectSytem="))
    result = analyze("verify", "--man=no", str(verifiable_unit))
    assert "Unknown key 'ProtectSytem'" in result.stderr


def test_unit_sandbox_exposure_is_low(verifiable_unit: Path) -> None:
    result = analyze("security", "--offline=true", str(verifiable_unit))
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", result.stdout)
    assert match, result.stdout[-500:] + result.stderr
    assert float(match.group(1)) <= 2.5, match.group(0)


def test_example_config_validates_and_shows_the_defaults() -> None:
    example = load_config(EXAMPLE)
    required = tomllib.loads(EXAMPLE.read_text())["agent"]
    minimal = AgentConfig.model_validate({"agent": {"id": required["id"], "key_file": required["key_file"]}})
    assert example == minimal, "agent.toml says its values are the defaults: keep them in step"
    assert example.agent.state_dir == Path("/var/lib/drone-agent")  # = the unit's StateDirectory


def test_install_script_parses() -> None:
    result = subprocess.run(["bash", "-n", str(INSTALL)], capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr


def run_install(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(INSTALL), *args], capture_output=True, text=True, timeout=60)


def test_dry_run_into_a_prefix_plans_every_step_and_changes_nothing(tmp_path: Path) -> None:
    prefix = tmp_path / "root"
    result = run_install("--dry-run", "--prefix", str(prefix), "--agent-id", "d7")
    assert result.returncode == 0, result.stderr
    out = result.stdout
    venv = f"{prefix}/opt/drone-agent/venv"
    assert f"-m venv {venv}" in out
    assert f"{venv}/bin/python -m pip install" in out and str(DEPLOY.parent) in out
    assert f"{prefix}/etc/systemd/system/drone-agent.service" in out
    assert f'{prefix}/etc/drone-agent/agent.toml from deploy/agent.toml with id = "d7"' in out
    assert f"32 random bytes to {prefix}/etc/drone-agent/swarm.key (mode 0600)" in out
    assert f"systemctl --root={prefix} enable drone-agent.service" in out
    assert EXEC_PATH == f"{venv}/bin/drone-agent".removeprefix(str(prefix))
    assert not prefix.exists()


def test_dry_run_on_the_system_plans_the_user_and_touches_nothing(tmp_path: Path) -> None:
    result = run_install("--dry-run", "--agent-id", "d7")
    assert result.returncode == 0, result.stderr
    has_user = subprocess.run(["id", "-u", "drone-agent"], capture_output=True).returncode == 0
    assert ("user drone-agent exists" in result.stdout) == has_user
    assert ("useradd --system" in result.stdout) == (not has_user)
    assert "chgrp drone-agent" in result.stdout and "chown drone-agent:drone-agent" in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--agent-id", "Bad Id"], "is not 1..32 characters"),
        (["--frobnicate"], "unknown option"),
        (["--source", "/nonexistent"], "not a drone-agent checkout"),
        (["--python", "/bin/false"], "not Python >= 3.11"),
    ],
)
def test_install_refuses_bad_arguments(tmp_path: Path, args: list[str], message: str) -> None:
    result = run_install("--dry-run", "--prefix", str(tmp_path / "root"), *args)
    assert result.returncode != 0 and message in result.stderr, result
    assert not (tmp_path / "root").exists()


def test_install_script_is_executable() -> None:
    assert os.access(INSTALL, os.X_OK)
