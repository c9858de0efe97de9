"""Suite-wide rules: tests marked ``vcan`` run only where a vcan0 interface exists.

On a kernel without SocketCAN they are skipped here and run instead inside a User-Mode
Linux guest by tests/test_vcan_in_uml.py.
"""

from __future__ import annotations

import pytest

from tests.links.pairs import vcan_available


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if vcan_available():
        return
    skip = pytest.mark.skip(reason="no vcan0 here (tests/test_vcan_in_uml.py runs these in a UML guest)")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)
