"""protocol/ stays pure: it imports no Zenoh, asyncio, sockets, threads or drone_agent.

pydantic itself pulls in `socket` (its plugin loader -> importlib.metadata -> email.utils), so the
subprocess check compares against a baseline (msgpack imported, one pydantic model defined); the
AST check holds protocol's own imports to the rule absolutely.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import protocol

FORBIDDEN = {"zenoh", "asyncio", "socket", "_socket", "ssl", "selectors", "threading", "drone_agent"}
NEVER_LOADED = {"zenoh", "asyncio", "drone_agent"}
PROBE = """
import json, sys
import msgpack
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator
class Baseline(BaseModel):  # the first model class makes pydantic look for plugins (importlib.metadata)
    x: int = Field(ge=0)
before = set(sys.modules)
import protocol, protocol.auth, protocol.codec, protocol.errors, protocol.keys, protocol.models, protocol.wire
print(json.dumps({"before": sorted(before), "after": sorted(sys.modules)}))
"""


def _roots(names: list[str]) -> set[str]:
    return {name.split(".")[0] for name in names}


def test_importing_protocol_loads_no_io_or_agent_modules() -> None:
    result = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=60, check=True)
    modules = json.loads(result.stdout)
    before, after = _roots(modules["before"]), _roots(modules["after"])
    assert "protocol" in after
    assert after & NEVER_LOADED == set()
    assert (after - before) & FORBIDDEN == set()


def test_protocol_sources_import_nothing_forbidden() -> None:
    package = Path(protocol.__file__).parent
    imported: dict[str, set[str]] = {}
    for source in sorted(package.glob("*.py")):
        tree = ast.parse(source.read_text(), filename=str(source))
        names: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
        imported[source.name] = names & FORBIDDEN
    assert "codec.py" in imported
    assert {name: bad for name, bad in imported.items() if bad} == {}
