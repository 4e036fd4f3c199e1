"""``quadarm campaign --backend ray --address``: a campaign joins a Ray cluster that was started on its own
(``ray start --head``, on 127.0.0.1), through the command line, and gives the local backend's rows.

In a module of its own: ``ray stop`` at the end ends every Ray process of the machine, which must not
hit the in-process cluster of tests/sitl/test_campaign.py.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs_tools.campaign import load_spec, run_campaign
from tests.sitl.test_campaign import _rows, _synthetic

pytestmark = pytest.mark.sitl
ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head() -> Iterator[str]:
    pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")
    ray_cli = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray")
    assert ray_cli, "the ray command is not on the PATH"
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    subprocess.run([ray_cli, "start", "--head", "--port", str(port), "--num-cpus", "2", "--node-ip-address",
                    "127.0.0.1", "--include-dashboard", "false", "--disable-usage-stats"],
                   check=True, capture_output=True, env=env, timeout=120)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True, env=env, timeout=120)


def test_a_campaign_joins_a_running_cluster_by_address_and_matches_the_local_backend(
        tmp_path: Path, ray_head: str) -> None:
    spec_path = _synthetic(tmp_path, [1, 2, 3, 9001])
    out = tmp_path / "ray"
    cmd = [sys.executable, "-m", "gcs_tools.cli", "campaign", str(spec_path), "--backend", "ray",
           "--address", ray_head, "--out", str(out)]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr  # the two runs of seed 9001 fail, as they must
    run_campaign(load_spec(spec_path), tmp_path / "local", "local", workers=2, show_progress=False)
    rows = _rows(out)
    assert len(rows) == 8 and rows == _rows(tmp_path / "local")


def test_a_cluster_that_is_not_there_is_a_clear_error(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")
    spec_path = _synthetic(tmp_path, [1])
    cmd = [sys.executable, "-m", "gcs_tools.cli", "campaign", str(spec_path), "--backend", "ray",
           "--address", f"127.0.0.1:{_free_port()}", "--out", str(tmp_path / "out")]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "cannot start or join the Ray cluster at 127.0.0.1:" in done.stderr, done.stderr
