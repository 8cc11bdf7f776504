"""Shared pytest configuration. Each helper keeps its own clearly marked section."""

from __future__ import annotations

import sys
from pathlib import Path

# --- live service (gateway daemon, broker, rig, demo): helpers in tests/live_conftest.py -------
# The live test modules import the helpers with ``from live_conftest import ...``; the fixture
# ``procs`` (children stopped by PID at teardown) is provided here for all of them.
sys.path.insert(0, str(Path(__file__).resolve().parent))
from live_conftest import procs  # noqa: E402,F401
