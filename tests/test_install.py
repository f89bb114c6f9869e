"""The laptop install on its own: a fresh virtual environment with only ``pip install
./clients/python`` decodes a capture to exactly the JSON lines ``ifi-gateway decode`` writes,
and has no gateway to import."""

from __future__ import annotations

import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest
from conftest import ROOT

from ifi_client.simulator import FaultInjector, Faults, Simulator

pytestmark = [pytest.mark.e2e,  # builds a virtual environment with pip
              pytest.mark.timeout(1200)]  # pip alone may take 600 s


@pytest.fixture(scope="module")
def laptop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("laptop")
    env_dir = base / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    # A copy, so the build leaves nothing behind in the checkout.
    src = shutil.copytree(ROOT / "clients" / "python", base / "src",
                          ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    p = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                        str(src)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return env_dir / "bin"


def test_the_laptop_install_decodes_a_capture_like_the_gateway(laptop: Path,
                                                               tmp_path: Path) -> None:
    capture = tmp_path / "match.bin"
    inj = FaultInjector(Faults(noise=0.01, drop=0.005), seed=5)
    capture.write_bytes(b"".join(inj.apply(p) for p in Simulator(source="rc").packets(2000))
                        + Simulator(source="oi").stream(300))
    ours = subprocess.run([str(laptop / "ifi-decode"), str(capture)], capture_output=True,
                          cwd=tmp_path, timeout=120)
    theirs = subprocess.run([sys.executable, "-m", "gateway", "decode", str(capture)],
                            capture_output=True, cwd=tmp_path, timeout=120)
    assert ours.returncode == 0 and theirs.returncode == 0, (ours.stderr, theirs.stderr)
    assert ours.stdout.count(b"\n") > 1900
    assert ours.stdout == theirs.stdout
    assert ours.stderr == theirs.stderr  # the same summary line


def test_the_laptop_install_has_no_gateway_and_no_serial(laptop: Path, tmp_path: Path) -> None:
    for module in ("gateway", "serial", "orjson", "aiohttp"):
        p = subprocess.run([str(laptop / "python"), "-c", f"import {module}"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=60)
        assert p.returncode != 0 and "ModuleNotFoundError" in p.stderr, module
    p = subprocess.run([str(laptop / "python"), "-c",
                        "import ifi_client, ifi_client.client, ifi_client.tools.watch"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert p.returncode == 0, p.stderr


def test_ifi_web_without_its_extra_says_what_to_install(laptop: Path, tmp_path: Path) -> None:
    p = subprocess.run([str(laptop / "ifi-web")], capture_output=True, text=True,
                       cwd=tmp_path, timeout=60)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "ifi-client[web]" in p.stderr
