"""recon.parallel.run_jobs: results, errors, and the two guarantees of its module doc
(Ctrl-C stops the pool; workers of a killed parent exit), on a slow job that leaves a
file when it starts and when it ends."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from recon.parallel import run_jobs

JOBS = textwrap.dedent('''
    import os, time
    from pathlib import Path

    def slow(folder, i, seconds):
        Path(folder, f"start_{i}").write_text(str(os.getpid()))
        time.sleep(seconds)
        Path(folder, f"done_{i}").write_text("")
        return i

    def fail(i):
        if i == 2:
            raise ValueError("job 2 failed")
        return i
''')

RUNNER = textwrap.dedent('''
    import sys
    sys.path.insert(0, sys.argv[1])
    from slowjobs import slow
    from recon.parallel import run_jobs
    try:
        run_jobs(slow, [(sys.argv[1], i, float(sys.argv[2])) for i in range(8)], workers=2)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
''')


@pytest.fixture()
def jobs_dir(tmp_path):
    (tmp_path / "slowjobs.py").write_text(JOBS)
    sys.path.insert(0, str(tmp_path))
    yield tmp_path
    sys.path.remove(str(tmp_path))
    sys.modules.pop("slowjobs", None)


def _wait_for(predicate, limit_s=60.0):
    """Poll until ``predicate()`` (a hang guard, not a timing assertion)."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _start(jobs_dir, seconds):
    return subprocess.Popen([sys.executable, "-c", RUNNER, str(jobs_dir), str(seconds)], start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_results_and_errors_in_and_out_of_process(jobs_dir):
    from slowjobs import fail, slow

    assert run_jobs(slow, [(str(jobs_dir), i, 0.0) for i in range(3)], workers=1) == [0, 1, 2]
    seen = []
    got = run_jobs(slow, [(str(jobs_dir), i, 0.0) for i in range(4)], workers=2, on_result=seen.append)
    assert sorted(got) == [0, 1, 2, 3] and seen == got
    for workers in (1, 2):
        with pytest.raises(ValueError, match="job 2 failed"):
            run_jobs(fail, [(i,) for i in range(5)], workers=workers)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_stops_the_pool_without_tracebacks(jobs_dir):
    proc = _start(jobs_dir, 3.0)
    assert _wait_for(lambda: len(list(jobs_dir.glob("start_*"))) >= 2)
    workers = [int(p.read_text()) for p in jobs_dir.glob("start_*")]
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal does: the whole process group
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in out
    assert "Traceback" not in err, err
    assert _wait_for(lambda: not any(_alive(pid) for pid in workers))
    started = len(list(jobs_dir.glob("start_*")))
    time.sleep(1.0)
    assert len(list(jobs_dir.glob("start_*"))) == started < 8  # nothing starts after the signal
    assert not list(jobs_dir.glob("done_*"))  # the running jobs were cancelled, not waited for


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_of_a_killed_parent_exit(jobs_dir):
    proc = _start(jobs_dir, 5.0)
    assert _wait_for(lambda: len(list(jobs_dir.glob("start_*"))) >= 2)
    workers = [int(p.read_text()) for p in jobs_dir.glob("start_*")]
    proc.kill()
    proc.communicate(timeout=60)
    assert _wait_for(lambda: not any(_alive(pid) for pid in workers))
    started = len(list(jobs_dir.glob("start_*")))
    time.sleep(1.5)
    assert len(list(jobs_dir.glob("start_*"))) == started < 8  # they did not work through the queue
    assert not list(jobs_dir.glob("done_*"))  # nor finished the job they held: they noticed the parent was gone
