"""Fixtures shared by the compose tests: one compose project of compose.yaml per test."""

from __future__ import annotations

import sys
import uuid
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from support import free_port  # noqa: E402
from test_compose import Compose, _require_docker  # noqa: E402


@pytest.fixture
def compose():
    """compose.yaml as its own project (``boxpush-test-XXXX``) with the router on a free host
    port; always ends with ``docker compose down -v --remove-orphans``."""
    _require_docker()
    c = Compose(f"boxpush-test-{uuid.uuid4().hex[:8]}", free_port())
    try:
        yield c
    finally:
        c.down()
