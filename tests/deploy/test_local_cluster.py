"""deploy/local_cluster.sh: `stop` ends the cluster `start` started, every process of it, and nothing else: not a
process that looks like Ray to `ray stop` (a `raylet`), nor the Ray instances of other users on the machine."""

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ray, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "local_cluster.sh"
LIMIT_S = 180


def _isolated() -> bool:
    """Inside a network namespace with loopback only (as .ci/run runs the tests)."""
    return sorted(os.listdir("/sys/class/net")) == ["lo"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _session_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[3])


def _in_session(sid: int) -> dict[int, str]:
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[3]) == sid:
                found[int(stat.parent.name)] = (stat.parent / "comm").read_text().strip()
        except (OSError, ValueError):
            continue
    return found


def _state(path: Path) -> dict[str, str]:
    return dict(line.split("=", 1) for line in path.read_text().splitlines() if "=" in line)


@pytest.fixture
def env(tmp_path):
    e = dict(os.environ)
    e.update(
        RAY=str(Path(sys.executable).with_name("ray")),
        PORT=str(_free_port()),
        DASHBOARD_PORT=str(_free_port()),
        DEXSAFE_CLUSTER_STATE=str(tmp_path / "cluster.state"),
        STOP_WAIT_S="20",
    )
    e.pop("RAY_ADDRESS", None)
    return e


def _run(args, env, **kw):
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=LIMIT_S, **kw)


def test_stop_without_start_says_so(env):
    done = _run(["bash", str(SCRIPT), "stop"], env)
    assert done.returncode == 1
    assert "no cluster started by this script" in done.stderr and env["DEXSAFE_CLUSTER_STATE"] in done.stderr


def test_stop_ends_exactly_the_cluster_it_started(env, tmp_path):
    if _isolated():
        start = ["bash", str(SCRIPT), "start", "1"]
    elif os.geteuid() == 0 and shutil.which("unshare") and _run(["unshare", "-n", "true"], env).returncode == 0:
        # The cluster's processes live on in the namespace after its shell exits: loopback only, as in CI.
        start = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec bash "$0" start 1', str(SCRIPT)]
    else:
        pytest.skip("needs a loopback-only network namespace (run under .ci/run, or as root with unshare)")
    # What `ray stop` would also kill: a process named raylet that this cluster did not start.
    decoy_bin = tmp_path / "raylet"
    shutil.copy("/bin/sleep", decoy_bin)
    decoy = subprocess.Popen([str(decoy_bin), "600"], start_new_session=True)
    state_file = Path(env["DEXSAFE_CLUSTER_STATE"])
    try:
        started = _run(start, env)
        assert started.returncode == 0, started.stdout + started.stderr
        state = _state(state_file)
        sid = int(state["SID"])
        members = _in_session(sid)
        assert {"gcs_server", "raylet"} <= set(members.values()), members
        assert state["SESSION_DIR"].startswith("/") and Path(state["SESSION_DIR"]).is_dir()
        assert decoy.pid not in members and _session_of(os.getpid()) != sid

        again = _run(["bash", str(SCRIPT), "start", "1"], env)
        assert again.returncode == 1 and "is still running" in again.stderr
        assert _run(["bash", str(SCRIPT), "status"], env).returncode == 0

        stopped = _run(["bash", str(SCRIPT), "stop"], env)
        assert stopped.returncode == 0, stopped.stdout + stopped.stderr
        assert f"stopped the cluster of session {sid}" in stopped.stdout
        assert _in_session(sid) == {}  # every process of the cluster, the workers raylet forked too
        assert not any(Path(f"/proc/{pid}").exists() for pid in members)
        assert decoy.poll() is None  # the look-alike lives on
        assert not state_file.exists()
        gone = _run(["bash", str(SCRIPT), "stop"], env)
        assert gone.returncode == 1 and "nothing to stop" in gone.stderr
    finally:
        if state_file.exists():  # a failed assertion: stop what this test started, and only that
            sid = int(_state(state_file)["SID"])
            for pid in _in_session(sid):
                try:
                    os.kill(pid, 9)
                except OSError:
                    pass
        decoy.kill()
        decoy.wait(timeout=10)
