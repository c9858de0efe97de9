"""deploy/install.sh and the configuration it installs: a dry run lists every step, a staged install
(--prefix) lands its files, a second run changes nothing, and uninstalling keeps data unless purged.

The staged install creates a real virtual environment but skips only pip (PIEZOD_INSTALL_SKIP_PIP=1),
which would need PyPI; no user is created and systemctl is not run under --prefix.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

from piezod.daemon.config import load_config

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "deploy" / "install.sh"
CONFIG = REPO / "deploy" / "piezod.toml"


def install(*args: str | Path, skip_pip: bool = True) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIEZOD_")}
    if skip_pip:
        env["PIEZOD_INSTALL_SKIP_PIP"] = "1"
    return subprocess.run(
        ["bash", str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=300, env=env, check=False
    )


def snapshot(root: Path) -> dict[str, tuple[int, str]]:
    """Every file under ``root`` outside the venv: its mode and a hash of its bytes."""
    files = {}
    for path in sorted(root.rglob("*")):
        if path.is_file() and "venv" not in path.relative_to(root).parts:
            files[str(path.relative_to(root))] = (path.stat().st_mode, hashlib.sha256(path.read_bytes()).hexdigest())
    return files


def test_the_example_configuration_is_valid() -> None:
    config = load_config(CONFIG)
    robots = [(r.name, r.link, r.node_id, r.emulated) for r in config.robots]
    assert robots == [
        ("stage-a", "socketcan:can0", 1, False),
        ("stage-b", "serial:/dev/ttyUSB0", 1, False),
        ("demo", "loopback", 1, True),  # the README says so: one emulated robot to try the service with
    ]
    assert config.robots[0].bitrate is None  # SocketCAN: the interface has the bit rate
    assert config.robots[1].baudrate == 921_600
    assert [len(r.calibration.build().speed_um_s) for r in config.robots] == [3, 1, 1]
    assert config.daemon.listen_host == "127.0.0.1" and config.daemon.api_key is None  # the key comes from a file


def test_the_script_parses() -> None:
    result = subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr
    assert os.access(SCRIPT, os.X_OK)


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck is not installed")
def test_shellcheck_is_content() -> None:
    result = subprocess.run(["shellcheck", str(SCRIPT)], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stdout + result.stderr


def test_help() -> None:
    result = install("--help")
    assert result.returncode == 0 and result.stdout.startswith("usage: ")
    for option in ("--dry-run", "--prefix DIR", "--uninstall", "--purge", "PIEZOD_INSTALL_SKIP_PIP"):
        assert option in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--bogus"], "unknown argument: --bogus"), (["--purge"], "--purge only goes with --uninstall")],
)
def test_bad_arguments_are_refused(args: list[str], message: str) -> None:
    result = install(*args)
    assert result.returncode == 2 and f"install.sh: {message}" in result.stderr


def test_a_dry_run_lists_every_step_and_changes_nothing() -> None:
    result = install("--dry-run", skip_pip=False)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert all(line.startswith("install.sh: ") for line in out.splitlines())
    # the user: created, or found (on a machine where piezod is installed)
    assert "would run: useradd --system --gid piezod --home-dir /var/lib/piezod" in out or "user piezod exists" in out
    assert "nologin" in out or "user piezod exists" in out
    assert "would run: usermod --append --groups dialout piezod" in out or "is in group dialout" in out
    assert "-m venv /opt/piezod/venv" in out or "virtual environment /opt/piezod/venv exists" in out
    assert f"would run: /opt/piezod/venv/bin/pip install --disable-pip-version-check --upgrade {REPO}" in out
    assert f"would run: install -m 0640 -- {CONFIG} /etc/piezod/piezod.toml" in out or "keeping /etc/piezod" in out
    assert "would create /etc/piezod/api-key" in out or "keeping the API key" in out
    assert "/etc/systemd/system/piezod.service" in out
    assert "would run: systemctl daemon-reload" in out
    assert "would run: systemctl enable --now piezod.service" in out
    assert out.rstrip().endswith("install.sh: dry run: nothing was changed")


@pytest.mark.slow  # a few seconds: python -m venv bootstraps pip
def test_a_staged_install_is_idempotent_and_uninstalls_cleanly(tmp_path: Path) -> None:
    root = tmp_path / "root"
    first = install("--prefix", root)
    assert first.returncode == 0, first.stderr
    assert "running: systemctl" not in first.stdout and "--prefix: not running systemctl" in first.stdout
    etc = root / "etc" / "piezod"
    unit = root / "etc" / "systemd" / "system" / "piezod.service"
    assert (root / "opt" / "piezod" / "venv" / "bin" / "python").exists()
    assert (root / "opt" / "piezod" / "README.md").read_bytes() == (REPO / "README.md").read_bytes()
    assert unit.read_bytes() == (REPO / "deploy" / "piezod.service").read_bytes()
    assert (etc / "piezod.toml").read_bytes() == CONFIG.read_bytes()
    key = etc / "api-key"
    assert stat.S_IMODE(key.stat().st_mode) == 0o640 and stat.S_IMODE((etc / "piezod.toml").stat().st_mode) == 0o640
    assert len(key.read_text().strip()) >= 40 and f"created the API key {key}" in first.stdout
    assert load_config(etc / "piezod.toml").robots  # what was installed is what the daemon reads

    before = snapshot(root)
    second = install("--prefix", root)
    assert second.returncode == 0, second.stderr
    assert snapshot(root) == before  # the key and the configuration unchanged, byte for byte
    assert f"keeping {etc}/piezod.toml" in second.stdout and f"keeping the API key {key}" in second.stdout

    (etc / "piezod.toml").write_text("# the lab's own\n")
    third = install("--prefix", root)
    assert third.returncode == 0 and (etc / "piezod.toml").read_text() == "# the lab's own\n"

    before = snapshot(root)
    rehearsed = install("--uninstall", "--purge", "--dry-run", "--prefix", root)
    assert rehearsed.returncode == 0, rehearsed.stderr
    assert f"would run: rm -rf -- {root}/opt/piezod" in rehearsed.stdout
    assert f"would run: rm -rf -- {etc}" in rehearsed.stdout
    assert snapshot(root) == before and unit.exists()

    removed = install("--uninstall", "--prefix", root)
    assert removed.returncode == 0, removed.stderr
    assert not unit.exists() and not (root / "opt" / "piezod").exists()
    assert key.exists() and (etc / "piezod.toml").exists()
    assert "kept" in removed.stdout and "--purge" in removed.stdout

    (root / "var" / "lib" / "piezod").mkdir(parents=True)  # what systemd's StateDirectory= would have made
    purged = install("--uninstall", "--purge", "--prefix", root)
    assert purged.returncode == 0, purged.stderr
    assert not etc.exists() and not (root / "var" / "lib" / "piezod").exists()
