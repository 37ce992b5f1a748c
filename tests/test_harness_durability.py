"""Evaluate's output folder under damage and contention: episode records edited by hand or by a
bug, unanswering Dask schedulers, two evaluates at once, a killed evaluate's workers, full disks,
read-only folders, temporaries left by a crash (issue 25)."""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tldr_gym.cli import main
from tldr_gym.evaluation import EvaluateConfig, evaluate, report
from tldr_gym.evaluation.harness import record_digest

ENV = "tldr_gym/Pendulum-v0"
TLDR_GYM = str(Path(sys.executable).parent / "tldr-gym")

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")


def _cfg(out: Path, **kw) -> EvaluateConfig:
    kw = {"episodes": 2, "n_jobs": 1, "progress": False, **kw}
    return EvaluateConfig(ENV, ["oracle", "pd"], str(out), **kw)


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, dict]:
    """A finished evaluate run (2 methods x 2 episodes), copied by each test that changes it."""
    out = tmp_path_factory.mktemp("finished") / "ev"
    return out, evaluate(_cfg(out))


def _copy(finished: tuple[Path, dict], tmp_path: Path) -> Path:
    out = tmp_path / "ev"
    shutil.copytree(finished[0], out)
    return out


def _episode(out: Path, method: str, i: int) -> Path:
    (path,) = (out / "episodes").glob(f"{method}_k*_none_ep{i:04d}.json")
    return path


# 1. an episode record that is valid JSON but wrong is not reused


def _edit_minus_one(r):
    r["rmse"] = r["steady_rmse"] = -1.0


def _edit_nan(r):
    r["steady_rmse"] = float("nan")


def _edit_no_steady(r):
    del r["steady_rmse"]


def _edit_method(r):
    r["method"] = "pd"


def _edit_string(r):
    r["rmse"] = "0.1"


def _edit_job(r):
    r["job"]["seed"] += 1


@pytest.mark.parametrize("edit", [_edit_minus_one, _edit_nan, _edit_no_steady, _edit_method, _edit_string, _edit_job])
@pytest.mark.parametrize("redigest", [False, True], ids=["as-edited", "digest-recomputed"])
def test_an_edited_episode_record_is_set_aside_and_rerun(finished, tmp_path, edit, redigest):
    out = _copy(finished, tmp_path)
    path = _episode(out, "oracle", 1)
    r = json.loads(path.read_text())
    edit(r)
    if redigest:  # the schema and the job catch what a consistent digest does not
        r["digest"] = record_digest(r)
    path.write_text(json.dumps(r))
    if edit is _edit_job and redigest:  # a consistent record of another job (an older version): replaced
        again = evaluate(_cfg(out))
        assert again["ran"] == 1 and again["summary"] == finished[1]["summary"]
        return
    with pytest.warns(RuntimeWarning, match=path.name):
        again = evaluate(_cfg(out))
    assert again["ran"] == 1 and again["skipped"] == 3
    # the rerun episode is the same computation, code path and inputs as the first: bitwise equal
    assert again["summary"] == finished[1]["summary"]
    assert list(path.parent.glob(path.name + ".corrupt*"))
    assert check_reused(out)


def check_reused(out: Path) -> bool:
    """Every episode file of ``out`` now passes as written (a third run reruns nothing)."""
    return evaluate(_cfg(out))["ran"] == 0


def test_an_episode_record_without_a_digest_is_rerun(finished, tmp_path):
    out = _copy(finished, tmp_path)
    path = _episode(out, "pd", 0)
    r = json.loads(path.read_text())
    del r["digest"]
    path.write_text(json.dumps(r))
    with pytest.warns(RuntimeWarning, match="no digest"):
        assert evaluate(_cfg(out))["ran"] == 1


def _rows(n: int, **override) -> list[dict]:
    rows = []
    for i in range(n):
        r = {"method": "tldr", "episode": i, "rmse": 1e-3 * (i + 1), "steady_rmse": 1e-5 * (i + 1), "effort": 1.0}
        rows.append(r)
    for i, fields in override.items():
        rows[int(i[1:])].update(fields)
    return rows


def test_the_table_states_the_episodes_each_cell_used():
    rows = _rows(8, e3={"steady_rmse": float("nan")})
    del rows[5]["steady_rmse"]
    s = report.summarise(rows, ["tldr"])[0]
    assert s["episodes"] == 8 and s["episodes_used"] == {"steady_rmse": 6}
    # the median over the 6 finite steady errors, not nan
    finite = sorted(r["steady_rmse"] for r in rows if math.isfinite(r.get("steady_rmse", math.nan)))
    assert s["median_steady_rmse"] == pytest.approx((finite[2] + finite[3]) / 2, rel=1e-12)  # one division
    line = report.markdown_table([s]).splitlines()[-1]
    assert "nan" not in line and "(n=6)" in line and line.startswith("| tldr | 8 |")
    whole = report.summarise(_rows(8), ["tldr"])[0]
    assert "episodes_used" not in whole and "(n=" not in report.markdown_table([whole])


# 5. Dask: a scheduler that never answers, a cluster without workers


@pytest.fixture
def silent_server():
    """A TCP server that accepts connections and never says a word."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held: list[socket.socket] = []
    stop = threading.Event()

    def serve():
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    stop.set()
    t.join()
    for c in held:
        c.close()
    srv.close()


def test_a_scheduler_that_accepts_and_never_answers_is_an_error(silent_server, tmp_path):
    cfg = _cfg(tmp_path / "ev", backend="dask", scheduler=silent_server, scheduler_timeout=1.0)
    t0 = time.monotonic()
    with pytest.raises(ValueError, match=f"no Dask scheduler answers at {silent_server} within 1 s"):
        evaluate(cfg)
    assert time.monotonic() - t0 < 30


def test_a_cluster_without_workers_is_an_error_naming_the_scheduler(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, protocol="tcp", dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        cfg = _cfg(tmp_path / "ev", backend="dask", scheduler=address, worker_wait=1.0)
        t0 = time.monotonic()
        with pytest.raises(ValueError, match=f"scheduler at {address} has no worker after 1 s"):
            evaluate(cfg)
        assert time.monotonic() - t0 < 30


# 7. one evaluate per output folder


def test_a_second_evaluate_into_the_same_folder_is_refused(finished, tmp_path, capsys):
    out = _copy(finished, tmp_path)
    with open(out / "evaluate.lock", "a") as lock:  # what a running evaluate holds
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        argv = ["evaluate", "--env", ENV, "--methods", "oracle", "pd", "--episodes", "2", "--jobs", "1"]
        assert main([*argv, "--no-progress", "--out", str(out)]) == 2
        assert f"tldr-gym evaluate: error: another tldr-gym evaluate is running on {out}" in capsys.readouterr().err
    assert evaluate(_cfg(out))["ran"] == 0  # released: the next one runs


# 8. a killed evaluate's workers exit


def _children(pid: int) -> list[int]:
    try:
        out = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(p) for p in out.split()]


def _alive(pid: int) -> bool:
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return False


@pytest.mark.slow
def test_the_workers_of_a_killed_evaluate_exit(tmp_path):
    """kill -9 of evaluate: its loky workers notice their parent is gone and exit (they used to
    idle on for minutes, ~480 MB each)."""
    argv = ["evaluate", "--env", ENV, "--methods", "oracle", "regressor", "--episodes", "40", "--jobs", "2"]
    proc = subprocess.Popen([TLDR_GYM, *argv, "--no-progress", "--out", str(tmp_path / "ev")])
    workers: list[int] = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not list((tmp_path / "ev" / "episodes").glob("*.json")):
            time.sleep(0.2)
        workers = [w for c in _children(proc.pid) for w in [c, *_children(c)]]
        assert workers, "evaluate started no worker processes"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.time() + 15
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        alive = [w for w in workers if _alive(w)]
        assert not alive, f"worker processes {alive} outlived the killed evaluate"
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in workers:  # the test's own processes, by pid
            if _alive(w):
                os.kill(w, signal.SIGKILL)


# 9. a full disk, a read-only folder, temporaries left by a crash


def test_a_full_disk_is_a_clear_error_and_leaves_no_temporary(tmp_path):
    """A real full disk: a 8 KiB tmpfs mounted in a private mount namespace (``unshare``)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    argv = ["evaluate", "--env", ENV, "--methods", "oracle", "--episodes", "1", "--jobs", "1", "--no-progress"]
    script = (
        f"mount -t tmpfs -o size=8k none {mnt} && {TLDR_GYM} {' '.join(argv)} --out {mnt}/ev; "
        f"echo rc=$?; ls -A {mnt}/ev {mnt}/ev/episodes"
    )
    try:
        done = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=300)
    except FileNotFoundError:
        pytest.skip("no unshare")
    if "mount:" in done.stderr or "unshare:" in done.stderr:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    assert "rc=2" in done.stdout, done.stdout + done.stderr
    assert f"tldr-gym evaluate: error: --out {mnt}/ev" in done.stderr and "No space left on device" in done.stderr
    assert "Traceback" not in done.stderr
    assert ".tmp" not in done.stdout  # the listing of the folder after the failure


def test_a_later_run_removes_the_temporaries_of_a_crashed_one(finished, tmp_path):
    out = _copy(finished, tmp_path)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a process that has ended: its temporaries are stale
    stale = [out / f".tracking.json.tmp{gone.pid}", _episode(out, "oracle", 0).with_suffix(f".json.tmp{gone.pid}")]
    for p in stale:
        p.write_text("{half")
    assert evaluate(_cfg(out))["ran"] == 0
    assert not any(p.exists() for p in stale)


def _make_read_only(folders: list[Path]) -> bool:
    """Make ``folders`` unwritable for this process: chmod for a user; as root (which chmod does not
    stop) the immutable attribute (``chattr +i``, EPERM on every write). False if neither holds."""
    for f in folders:
        if os.geteuid() == 0:
            if subprocess.run(["chattr", "+i", str(f)], capture_output=True).returncode != 0:
                return False
        else:
            f.chmod(0o555)
    try:
        (folders[0] / "probe").touch()
    except OSError:
        return True
    (folders[0] / "probe").unlink()
    return False


def _make_writable(folders: list[Path]) -> None:
    for f in folders:
        if os.geteuid() == 0:
            subprocess.run(["chattr", "-i", str(f)], capture_output=True)
        else:
            f.chmod(0o755)


def test_a_finished_run_in_a_read_only_folder_is_reported_without_writing(finished, tmp_path, capsys):
    out = _copy(finished, tmp_path)
    _episode(out, "pd", 1).unlink()
    folders = [out, out / "episodes"]
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    if not _make_read_only(folders):
        _make_writable(folders)
        pytest.skip("cannot make a folder read-only here")
    try:
        # one episode still to run: a clear error naming the folder
        with pytest.raises(ValueError, match=f"--out {out} is read-only and 1 of its 4 episodes are still to run"):
            evaluate(_cfg(out))
        # a finished run (pd's second episode dropped from the config): reported, nothing written
        argv = ["evaluate", "--env", ENV, "--methods", "oracle", "--episodes", "2", "--jobs", "1", "--no-progress"]
        assert main([*argv, "--out", str(out)]) == 0
        printed = capsys.readouterr().out
        assert "0 episodes run, 2 reused" in printed and "is read-only: reported, nothing written" in printed
        assert "| oracle | 2 |" in printed
    finally:
        _make_writable(folders)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before


def test_a_write_error_names_the_folder(finished, tmp_path, monkeypatch):
    """A disk that fills up mid-file (ENOSPC from the write itself): the simulated part is only the
    errno; the temporary the write began is removed."""
    from tldr_gym import outputs

    out = _copy(finished, tmp_path)
    real = outputs._put

    def fill(tmp, data):
        real(tmp, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))

    monkeypatch.setattr(outputs, "_put", fill)
    with pytest.raises(ValueError, match=rf"--out {out} cannot be written \(writing \w+\.json\): No space left"):
        evaluate(_cfg(out))
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
