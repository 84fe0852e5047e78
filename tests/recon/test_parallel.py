"""recon.parallel.run_jobs: results, errors, and the two guarantees of its module doc
(Ctrl-C stops the pool; workers of a killed parent exit), on a slow job that leaves a
file when it starts and when it ends."""

import json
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

    def torch_threads(i):
        import torch
        return torch.get_num_threads()

    def fail(i):
        if i == 2:
            raise ValueError("job 2 failed")
        return i
''')

RUNNER = textwrap.dedent('''
    import signal, sys
    signal.signal(signal.SIGINT, signal.default_int_handler)  # a background shell may have left it ignored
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


def test_workers_compute_at_the_parents_torch_thread_count(jobs_dir):
    """A worker's float reductions run at the parent's thread count, so a job's numbers
    do not depend on whether it ran in a worker (a bench's rows at --workers 1 and 2)."""
    import torch

    from slowjobs import torch_threads

    before = torch.get_num_threads()
    try:
        for threads in (1, 3):
            torch.set_num_threads(threads)
            assert run_jobs(torch_threads, [(i,) for i in range(2)], workers=2) == [threads, threads]
    finally:
        torch.set_num_threads(before)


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


FLAKY = textwrap.dedent('''
    from pathlib import Path

    def flaky(folder, i):
        """Fails on its first attempt (a marker file remembers it), then succeeds."""
        marker = Path(folder, f"attempt_{i}")
        if not marker.exists():
            marker.write_text("1")
            raise RuntimeError(f"item {i}: first attempt fails")
        return i
''')


def _untimed(record):
    """A meta.json record without its timings (the only thing two runs may differ in)."""
    if isinstance(record, dict):
        return {k: _untimed(v) for k, v in record.items() if k not in ("seconds", "timings")}
    if isinstance(record, list):
        return [_untimed(v) for v in record]
    return record


RAY_CHECKS = textwrap.dedent('''
    import importlib, json, sys
    from pathlib import Path

    import ray
    import ray.cloudpickle

    folder = Path(sys.argv[1])
    sys.path.insert(0, str(folder))
    flaky_module = importlib.import_module("flakyjobs")
    from eval.synth import ScanSetConfig, write_scan_set
    from recon.parallel import ExecutorConfig, run_jobs

    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    ray.cloudpickle.register_pickle_by_value(flaky_module)  # the test's module is not on the workers' path
    try:
        cfg = ScanSetConfig(count=2, seed=5, workers=2, tiny=True)
        write_scan_set(folder / "local", cfg, progress=False)
        write_scan_set(folder / "ray", cfg, progress=False, executor=ExecutorConfig(backend="ray"))
        jobs = [(str(folder), i) for i in range(3)]
        retried = run_jobs(flaky_module.flaky, jobs, workers=2, executor=ExecutorConfig(backend="ray", retries=1))
        for marker in folder.glob("attempt_*"):
            marker.unlink()
        try:
            run_jobs(flaky_module.flaky, jobs, workers=2, executor=ExecutorConfig(backend="ray", retries=0))
            error = None
        except RuntimeError as exc:
            error = str(exc)
        attempted = sorted(int(m.name.split("_")[1]) for m in folder.glob("attempt_*"))
    finally:
        ray.shutdown()
    print(json.dumps({"retried": sorted(retried), "error": error, "attempted": attempted}))
''')


def test_ray_backend_same_files_retries_and_errors(tmp_path):
    """On a local Ray instance: the same scans, byte for byte, as the local pool; a failed
    item is retried (--retries) and, past its retries, its error reaches the caller and no
    further item starts. Ray runs in a child process: an abort inside Ray is then this
    test's failure, with Ray's words, rather than the end of the whole test run."""
    pytest.importorskip("ray")
    (tmp_path / "flakyjobs.py").write_text(FLAKY)
    proc = subprocess.run([sys.executable, "-c", RAY_CHECKS, str(tmp_path)], capture_output=True, text=True,
                          timeout=600, cwd=os.getcwd())
    assert proc.returncode == 0, proc.stderr[-4000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    for i in range(2):
        a, b = (tmp_path / backend / f"scan_0000{i}" for backend in ("local", "ray"))
        assert (a / "scan.ply").read_bytes() == (b / "scan.ply").read_bytes(), f"scan {i} differs"
        assert _untimed(json.loads((a / "meta.json").read_text())) == _untimed(
            json.loads((b / "meta.json").read_text()))  # the same record but for how long each stage took
    assert got["retried"] == [0, 1, 2]  # each failed once, was retried, and passed
    assert got["error"] is not None and "first attempt fails" in got["error"]
    assert got["attempted"] == [0, 1]  # two CPUs: two items ran and failed, the third never started


def test_executor_settings_are_checked():
    from recon.errors import InputError
    from recon.parallel import ExecutorConfig

    with pytest.raises(InputError, match="only --backend ray joins a cluster"):
        run_jobs(print, [(1,)], workers=1, executor=ExecutorConfig(address="10.0.0.1:6379"))
    with pytest.raises(InputError, match="retries: expected an integer >= 0"):
        ExecutorConfig(backend="ray", retries=-1).validate()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process groups")
def test_ctrl_c_on_ray_leaves_only_complete_items(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "scans"
    argv = ["synth", "scans", "--count", "6", "--tiny", "--workers", "2", "--backend", "ray", "-o", str(out)]
    script = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
              f"from recon.cli import main; sys.exit(main({argv!r}))")  # SIGINT as in a terminal, wherever pytest runs
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert _wait_for(lambda: any(out.glob("scan_*")), limit_s=120)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "scans are complete" in err
    complete = [d for d in out.glob("scan_*") if (d / "meta.json").is_file()]
    assert len(complete) < 6 and f"{len(complete)} of 6 scans are complete" in err
    from recon.io import read_mesh

    for d in complete:  # what counts as complete is whole: meta.json is written last
        assert len(read_mesh(d / "scan.ply").faces) > 0
