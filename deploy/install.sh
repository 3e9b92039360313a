#!/usr/bin/env bash
# Install drone-agent as a systemd service: its user, a venv under /opt/drone-agent, the unit, an
# example config and a swarm key. Idempotent: run it again to upgrade; existing config and key stay.
set -euo pipefail

usage() {
    cat <<'EOF'
usage: install.sh [--source DIR] [--agent-id ID] [--python PY] [--prefix DIR] [--start] [--dry-run]

  --source DIR    project checkout to install (default: the one holding this script)
  --agent-id ID   agent id written into a new /etc/drone-agent/agent.toml (default: from hostname)
  --python PY     interpreter for the venv, Python >= 3.11 (default: python3)
  --prefix DIR    install into DIR instead of / (image staging, tests): no user is created and the
                  unit is enabled with systemctl --root
  --start         (re)start the service once installed (default: enable only; edit the config first)
  --dry-run       print what would be done, change nothing
EOF
}

SOURCE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
AGENT_ID=""
PYTHON=python3
PREFIX=""
START=0
DRY_RUN=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --source) SOURCE="${2:?--source needs a directory}"; shift 2 ;;
        --agent-id) AGENT_ID="${2:?--agent-id needs an id}"; shift 2 ;;
        --python) PYTHON="${2:?--python needs an interpreter}"; shift 2 ;;
        --prefix) PREFIX="${2:?--prefix needs a directory}"; PREFIX="${PREFIX%/}"; shift 2 ;;
        --start) START=1; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option: $1" >&2; usage >&2; exit 2 ;;
    esac
done

USER_NAME=drone-agent
UNIT=drone-agent.service
VENV="$PREFIX/opt/drone-agent/venv"
ETC_DIR="$PREFIX/etc/drone-agent"
UNIT_DIR="$PREFIX/etc/systemd/system"
CONFIG="$ETC_DIR/agent.toml"
KEY="$ETC_DIR/swarm.key"

say() { echo "install.sh: $*"; }
die() { echo "install.sh: error: $*" >&2; exit 1; }
run() {
    if [[ $DRY_RUN == 1 ]]; then
        printf '+'; printf ' %q' "$@"; printf '\n'
    else
        "$@"
    fi
}

[[ -f "$SOURCE/pyproject.toml" && -f "$SOURCE/deploy/$UNIT" ]] \
    || die "$SOURCE is not a drone-agent checkout (no pyproject.toml or deploy/$UNIT)"
if [[ -z "$AGENT_ID" ]]; then
    AGENT_ID="$(hostname | tr 'A-Z' 'a-z' | tr -c 'a-z0-9_\n-' '-' | cut -c1-32)"
fi
[[ "$AGENT_ID" =~ ^[a-z0-9_-]{1,32}$ ]] || die "agent id '$AGENT_ID' is not 1..32 characters of [a-z0-9_-]"
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null \
    || die "$PYTHON is not Python >= 3.11 (choose one with --python)"
if [[ -z "$PREFIX" && $DRY_RUN == 0 && $EUID -ne 0 ]]; then
    die "run as root (or use --prefix DIR / --dry-run)"
fi

# 1. The service user: a system account with no login and no home of its own.
if [[ -n "$PREFIX" ]]; then
    say "prefix install: not creating user $USER_NAME (create it in the target system)"
elif id -u "$USER_NAME" >/dev/null 2>&1; then
    say "user $USER_NAME exists"
else
    for group in video dialout; do
        getent group "$group" >/dev/null || run groupadd --system "$group"
    done
    run useradd --system --user-group --home-dir /var/lib/drone-agent --no-create-home \
        --shell /usr/sbin/nologin --comment "drone-agent service" "$USER_NAME"
fi

# 2. The venv and the project (pip upgrades in place on a re-run).
if [[ -x "$VENV/bin/python" ]]; then
    say "venv $VENV exists"
else
    run "$PYTHON" -m venv "$VENV"
fi
run "$VENV/bin/python" -m pip install --no-input --disable-pip-version-check --upgrade "$SOURCE"
if [[ $DRY_RUN == 0 && ! -x "$VENV/bin/drone-agent" ]]; then
    die "$VENV/bin/drone-agent is missing: the project must declare the drone-agent console script"
fi

# 3. The unit (ours: always replaced) and the example config (the operator's: never replaced).
run install -D -m 0644 "$SOURCE/deploy/$UNIT" "$UNIT_DIR/$UNIT"
run install -d -m 0755 "$ETC_DIR"
if [[ -e "$CONFIG" ]]; then
    say "keeping existing $CONFIG"
elif [[ $DRY_RUN == 1 ]]; then
    say "would write $CONFIG from deploy/agent.toml with id = \"$AGENT_ID\" (mode 0640)"
else
    tmp="$(mktemp "$ETC_DIR/.agent.toml.XXXXXX")"
    sed "s/^id = \"drone-01\"/id = \"$AGENT_ID\"/" "$SOURCE/deploy/agent.toml" > "$tmp"
    chmod 0640 "$tmp"
    mv "$tmp" "$CONFIG"
fi

# 4. The swarm key: 32 random bytes. Copy the same file to every drone of the swarm; an existing
#    key is never overwritten. Mode 0600 owned by the service user, because protocol/auth.py refuses
#    a key any group can read; the unit's ProtectSystem=strict keeps /etc read-only to the agent.
if [[ -e "$KEY" ]]; then
    say "keeping existing $KEY"
    if [[ "$(stat -c %a "$KEY")" != *00 ]]; then
        say "warning: $KEY is readable by group or others and the agent will refuse it: chmod 600 it"
    fi
elif [[ $DRY_RUN == 1 ]]; then
    say "would write 32 random bytes to $KEY (mode 0600)"
else
    tmp="$(mktemp "$ETC_DIR/.swarm.key.XXXXXX")"
    head -c 32 /dev/urandom > "$tmp"
    chmod 0600 "$tmp"
    mv "$tmp" "$KEY"
fi
if [[ -z "$PREFIX" ]]; then
    run chgrp "$USER_NAME" "$CONFIG"
    run chown "$USER_NAME:$USER_NAME" "$KEY"
fi

# 5. Enable (and optionally start) the unit.
if [[ -n "$PREFIX" ]]; then
    run systemctl --root="$PREFIX" enable "$UNIT"
elif [[ -d /run/systemd/system ]]; then
    run systemctl daemon-reload
    run systemctl enable "$UNIT"
    if [[ $START == 1 ]]; then
        run systemctl restart "$UNIT"
    fi
else
    run systemctl --root=/ enable "$UNIT"
    say "systemd is not running here: the unit is enabled for the next boot"
fi
say "done: edit $CONFIG, then: systemctl restart $UNIT; journalctl -u $UNIT -f"
