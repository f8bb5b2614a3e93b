"""Fixtures of the multihost suite (run by scripts/multihost as root, inside its monitor
namespace); elsewhere every test here skips."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.multihost.rig import Hosts, available


@pytest.fixture
def hosts(tmp_path: Path) -> Iterator[Hosts]:
    if not available():
        pytest.skip("needs the three network namespaces of scripts/multihost")
    rig = Hosts(tmp_path)
    try:
        yield rig
    finally:
        rig.close()
