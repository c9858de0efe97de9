"""/docs and /redoc on a lab machine without internet: every asset they load is served by the daemon itself."""

from __future__ import annotations

import re
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from piezod.api.app import create_app
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    daemon = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}}))
    await daemon.start()
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(daemon)), base_url="http://piezod") as c:
        yield c
    await daemon.close()


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
async def test_the_docs_need_nothing_from_outside(api: httpx.AsyncClient, page: str) -> None:
    html = await api.get(page)
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    assets = re.findall(r"""(?:src|href)=["']([^"']+)["']""", html.text) + re.findall(r"url: ?'([^']+)'", html.text)
    assert assets, html.text
    outside = [a for a in assets if re.match(r"(https?:)?//", a)]
    assert not outside, f"{page} loads {outside} from outside the daemon"
    assert "fonts.googleapis" not in html.text and "cdn" not in html.text.lower()
    for asset in assets:
        answer = await api.get(asset)
        assert answer.status_code == 200 and len(answer.content) > 100, asset
