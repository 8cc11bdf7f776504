"""The systemd unit: `systemd-analyze verify` on a copy pointed at the test venv, and the
hardening exposure of `systemd-analyze security --offline=yes` (skipped without systemd)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from vdyn.config import load_config

UNIT_DIR = Path(__file__).resolve().parents[2] / "systemd"
UNIT = UNIT_DIR / "vdyn-gateway.service"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed")


def _unit_copy(tmp_path: Path) -> Path:
    vdyn = Path(sys.executable).with_name("vdyn")
    text = re.sub(r"^ExecStart=\S+", f"ExecStart={vdyn}", UNIT.read_text(), flags=re.M)
    copy = tmp_path / UNIT.name
    copy.write_text(text)
    return copy


def _directives(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_declares_the_service_contract():
    d = _directives(UNIT.read_text())
    assert d["Type"] == ["notify"]
    assert d["Restart"] == ["on-failure"]
    assert d["WatchdogSec"]
    assert d["DynamicUser"] == ["yes"] or d.get("User")
    assert "--config /etc/vdyn/gateway.toml" in d["ExecStart"][0]
    for key in ("CPUSchedulingPolicy", "CPUAffinity", "LimitMEMLOCK"):
        assert key in d, key


def test_example_config_beside_the_unit_loads():
    path = UNIT_DIR / "gateway.toml"
    config = load_config(path)
    doc = tomllib.loads(path.read_text())
    assert config.can["interface"] == doc["can"]["interface"]
    assert config.gateway.reconnect_max == doc["gateway"]["reconnect_max"]


@needs_analyze
def test_systemd_analyze_verify_passes(tmp_path):
    copy = _unit_copy(tmp_path)
    proc = subprocess.run([ANALYZE, "verify", str(copy)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "vdyn-gateway.service" not in proc.stderr, proc.stderr


@needs_analyze
def test_systemd_analyze_verify_catches_a_broken_copy(tmp_path):
    copy = _unit_copy(tmp_path)
    copy.write_text(copy.read_text().replace("Type=notify", "Type=bogus"))
    proc = subprocess.run([ANALYZE, "verify", str(copy)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode != 0 or "bogus" in proc.stderr


@needs_analyze
def test_security_exposure_at_most_3(tmp_path):
    copy = _unit_copy(tmp_path)
    proc = subprocess.run([ANALYZE, "security", "--offline=yes", str(copy)],
                          capture_output=True, text=True, timeout=60)
    if "Unknown option" in proc.stderr or "unrecognized option" in proc.stderr:
        pytest.skip("this systemd-analyze has no --offline")
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", proc.stdout)
    assert match, proc.stdout[-2000:] + proc.stderr
    assert float(match.group(1)) <= 3.0
