"""schemathesis against the live OpenAPI schema of a running `piezod serve`, with the API key.

Every check runs but one: ``positive_data_acceptance`` expects every schema-valid body to be
accepted, while piezod rightly refuses some with a 422 the schema cannot express (a t range
that is empty, a curve with a pole, a start outside the tube). /v1/events is a stream that
never ends, so it is left out here and tested end to end instead.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

KEY = "schemathesis-key-0123456789"


@pytest.mark.timeout(300)
def test_no_5xx_and_responses_match_the_schema(tmp_path: Path) -> None:
    config = tmp_path / "piezod.toml"
    config.write_text(f'[daemon]\napi_key = "{KEY}"\n', encoding="utf-8")
    server = subprocess.Popen(
        [sys.executable, "-m", "piezod.cli", "serve", "--config", str(config), "--state-dir", str(tmp_path / "state"),
         "--port", "0"],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    url: list[str] = []
    ready = threading.Event()

    def drain() -> None:
        assert server.stderr is not None
        for line in server.stderr:
            match = re.search(r"API on (http://127\.0\.0\.1:\d+)", line)
            if match:
                url.append(match.group(1))
                ready.set()

    threading.Thread(target=drain, daemon=True).start()
    try:
        assert ready.wait(30), "the server did not start"
        schemathesis = Path(sys.executable).with_name("schemathesis")
        result = subprocess.run(
            [str(schemathesis), "run", f"{url[0]}/openapi.json", "-H", f"X-API-Key: {KEY}", "--checks", "all",
             "--exclude-checks", "positive_data_acceptance", "--exclude-path", "/v1/events", "-n", "25", "--seed", "7",
             "--request-timeout", "30", "--no-color"],
            capture_output=True, text=True, timeout=280, cwd=tmp_path,  # it keeps a .schemathesis/ where it runs
        )  # fmt: skip
        assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-2000:]
        assert "generated" in result.stdout and " passed" in result.stdout
    finally:
        server.terminate()
        assert server.wait(timeout=30) == 0
