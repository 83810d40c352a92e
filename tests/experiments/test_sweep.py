"""Sweeps: per-run directories, done markers, failure reports, resumption, process pool and Ray backends."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from process_status import alive

from sb3_driqn.experiments.sweep import SweepUnit, load_results, previous_attempts, run_sweep, total_elapsed, unit_state


def double_or_fail(unit, run_dir):
    """Cheap fake run: writes a file, fails on demand, otherwise returns twice its input."""
    config = unit.config
    (run_dir / "trace.txt").write_text("started\n")
    gate = config.get("fail_unless_exists")
    if config.get("fail") or (gate is not None and not Path(gate).exists()):
        raise RuntimeError(f"boom in {unit.run_id}")
    if config.get("die"):
        time.sleep(config.get("sleep", 0.0))
        deadline = time.time() + 60
        while config.get("die_once_started") and not Path(config["die_once_started"]).exists() and time.time() < deadline:
            time.sleep(0.01)  # another run must be in flight when this worker dies
        if config["die"] == "sigterm":  # looks like the pool's own SIGTERM of its other workers
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(10)
        os._exit(3)  # the worker process disappears without reporting anything
    if config.get("interrupt"):
        raise KeyboardInterrupt
    first_attempt = not (run_dir / "ran_before").exists()
    (run_dir / "ran_before").touch()
    # "in_flight_sleep": long on the first attempt, so that the run is still in flight however slowly the pool
    # notices another worker's death (a fixed short sleep could end first on a loaded machine)
    time.sleep(config.get("in_flight_sleep", 0.0) if first_attempt else 0.0)
    time.sleep(config.get("sleep", 0.0))
    return {"value": 2 * config["x"], "pid": os.getpid()}


def make_units(n, extra=None):
    extra = extra or {}
    return [SweepUnit(f"m/setting/seed_{i}", {"x": i, **extra.get(i, {})}) for i in range(n)]


def test_sequential_sweep_records_results_failures_and_resumes(tmp_path):
    gate = tmp_path / "fixed"
    units = make_units(3, {1: {"fail_unless_exists": str(gate)}})
    summary = run_sweep(units, double_or_fail, tmp_path / "out", progress=False)

    assert [o.status for o in summary.outcomes] == ["done", "failed", "done"]
    assert summary.results() == {
        "m/setting/seed_0": {"value": 0, "pid": os.getpid()},
        "m/setting/seed_2": {"value": 4, "pid": os.getpid()},
    }
    run0, run1 = tmp_path / "out/m/setting/seed_0", tmp_path / "out/m/setting/seed_1"
    assert unit_state(run0) == "done" and (run0 / "done").is_file()
    assert json.loads((run0 / "result.json").read_text())["value"] == 0
    assert json.loads((run0 / "unit.json").read_text()) == {"run_id": "m/setting/seed_0", "config": {"x": 0}}
    assert unit_state(run1) == "failed" and not (run1 / "done").exists()
    traceback_text = (run1 / "error.txt").read_text()
    assert "RuntimeError: boom in m/setting/seed_1" in traceback_text and "double_or_fail" in traceback_text

    stored = json.loads((tmp_path / "out/sweep.json").read_text())
    assert (stored["total"], stored["done"], stored["failed"], stored["complete"]) == (3, 2, 1, False)
    assert stored["failures"][0]["run_id"] == "m/setting/seed_1"
    assert stored["failures"][0]["traceback"] == str(run1 / "error.txt")
    assert stored["failures"][0]["traceback_text"].endswith("RuntimeError: boom in m/setting/seed_1\n")
    assert "double_or_fail" in stored["failures"][0]["traceback_text"]
    assert "FAILED m/setting/seed_1" in summary.format()

    # Re-run after fixing the cause: finished runs are skipped (not executed again), the failed one is retried.
    (run0 / "trace.txt").unlink()
    gate.touch()
    again = run_sweep(units, double_or_fail, tmp_path / "out", progress=False)
    assert [o.status for o in again.outcomes] == ["skipped", "done", "skipped"]
    assert not (run0 / "trace.txt").exists(), "a finished run must not be executed again"
    assert again.complete and again.results()["m/setting/seed_1"]["value"] == 2
    assert unit_state(run1) == "done" and not (run1 / "error.txt").exists()
    assert "boom" in (run1 / "error.attempt1.txt").read_text()
    status = json.loads((run1 / "status.json").read_text())
    assert status["attempt"] == 2
    # every attempt's time is kept, not just the last one's
    attempts = previous_attempts(status)
    assert [(entry["attempt"], entry["state"]) for entry in attempts] == [(1, "failed"), (2, "done")]
    assert all(entry["elapsed_s"] >= 0 for entry in attempts)
    assert total_elapsed(status) == pytest.approx(sum(entry["elapsed_s"] for entry in attempts))
    assert set(load_results(tmp_path / "out")) == {u.run_id for u in units}


def test_attempts_of_a_status_written_before_they_were_kept():
    # a 0.1.0 status describes only its last attempt: the run's total time is unknown after several attempts
    old = {"state": "done", "attempt": 3, "started": 10.0, "finished": 20.0, "elapsed_s": 10.0, "host": "vm", "pid": 7}
    assert previous_attempts(old) == [
        {"attempt": 3, "state": "done", "started": 10.0, "finished": 20.0, "elapsed_s": 10.0, "host": "vm", "pid": 7}
    ]
    assert total_elapsed(old) is None and total_elapsed({**old, "attempt": 1}) == 10.0
    # an attempt left "running" was lost with its process
    lost = previous_attempts({"state": "running", "attempt": 1, "started": 5.0})
    assert lost == [{"attempt": 1, "state": "lost", "started": 5.0}]
    assert total_elapsed({"state": "done", "attempt": 2, "elapsed_s": 3.0, "attempts": lost}) is None
    assert previous_attempts({}) == []


def test_a_lost_attempt_gets_its_time_estimated_from_its_newest_file(tmp_path):
    """A worker killed with the machine leaves its status "running"; the next attempt records it as lost, with the
    time of the newest file it wrote (here its training log, 120 s after its start) as ``last_seen``. The run's
    total time stays unknown: that end is an estimate, and the work after the last checkpoint was done twice."""
    from sb3_driqn.experiments.sweep import run_unit

    unit = make_units(1)[0]
    run_dir = tmp_path / "out" / unit.run_id
    run_dir.mkdir(parents=True)
    started = 1_000_000.0
    (run_dir / "status.json").write_text(json.dumps({"state": "running", "attempt": 1, "started": started, "pid": 1}))
    log = run_dir / "progress.csv"
    log.write_text("time/total_timesteps\n100\n")
    os.utime(log, (started + 120.0, started + 120.0))
    stale = run_dir / "old_file.txt"  # written before that attempt began: not its activity
    stale.write_text("x")
    os.utime(stale, (started - 50.0, started - 50.0))
    assert run_unit(double_or_fail, unit, run_dir).status == "done"
    status = json.loads((run_dir / "status.json").read_text())
    lost, done = previous_attempts(status)
    assert lost == {
        "attempt": 1,
        "state": "lost",
        "started": started,
        "pid": 1,
        "last_seen": started + 120.0,
        "elapsed_s": 120.0,
        "elapsed_estimated": True,
    }
    assert done["state"] == "done" and done["attempt"] == 2
    assert total_elapsed(status) is None


def test_interrupted_run_stays_unfinished_and_is_restarted(tmp_path):
    units = make_units(3, {1: {"interrupt": True}})
    with pytest.raises(KeyboardInterrupt):
        run_sweep(units, double_or_fail, tmp_path, progress=False)
    stored = json.loads((tmp_path / "sweep.json").read_text())
    assert stored["interrupted"] and [r["status"] for r in stored["runs"]] == ["done", "not_run", "not_run"]
    assert unit_state(tmp_path / "m/setting/seed_1") == "unfinished"
    assert unit_state(tmp_path / "m/setting/seed_2") == "new"

    units[1] = SweepUnit("m/setting/seed_1", {"x": 1, "interrupt": False})
    with pytest.raises(ValueError, match="different configuration.*interrupt"):
        run_sweep(units, double_or_fail, tmp_path, progress=False)
    (tmp_path / "m/setting/seed_1/unit.json").unlink()  # forget the run's configuration: then it may change
    units[1] = SweepUnit("m/setting/seed_1", {"x": 1})
    summary = run_sweep(units, double_or_fail, tmp_path, progress=False)
    assert [o.status for o in summary.outcomes] == ["skipped", "done", "done"]


def test_bad_arguments_are_refused_with_clear_messages(tmp_path):
    units = make_units(2)
    with pytest.raises(ValueError, match="backend='slurm' is not one of"):
        run_sweep(units, double_or_fail, tmp_path, backend="slurm")
    with pytest.raises(ValueError, match="workers=0 must be a positive integer"):
        run_sweep(units, double_or_fail, tmp_path, workers=0)
    with pytest.raises(ValueError, match="appears twice"):
        run_sweep(units + units[:1], double_or_fail, tmp_path)
    with pytest.raises(ValueError, match="relative path"):
        SweepUnit("../escape")
    with pytest.raises(ValueError, match="JSON-serialisable"):
        SweepUnit("a", {"x": object()})
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(ValueError, match="cannot be created"):
        run_sweep(units, double_or_fail, blocker / "sub", progress=False)
    if os.geteuid() != 0:  # root can write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(ValueError, match="not a writable directory"):
            run_sweep(units, double_or_fail, locked, progress=False)


def test_process_pool_runs_in_parallel_and_survives_a_dying_worker(tmp_path):
    # The dying run waits 1 s, so the other three (instant) have reported by then: a process pool fails every run
    # still in flight when one of its workers dies, and a run that happened to be running would be recorded as
    # lost rather than with its own error (which made this test flaky).
    units = make_units(4, {0: {"die": True, "sleep": 1.0}, 2: {"fail": True}})
    summary = run_sweep(units, double_or_fail, tmp_path, workers=2, progress=False)
    statuses = {o.run_id: o.status for o in summary.outcomes}
    assert statuses == {
        "m/setting/seed_0": "failed",
        "m/setting/seed_1": "done",
        "m/setting/seed_2": "failed",
        "m/setting/seed_3": "done",
    }
    results = summary.results()
    assert all(result["pid"] != os.getpid() for result in results.values()), "runs must execute in worker processes"
    assert "died without a result" in (tmp_path / "m/setting/seed_0/error.txt").read_text()
    assert "RuntimeError: boom" in (tmp_path / "m/setting/seed_2/error.txt").read_text()


def attempts(run_dir):
    return json.loads((run_dir / "status.json").read_text())["attempt"]


@pytest.mark.slow  # three or four process pools, each spawning workers that import torch
def test_runs_in_flight_with_a_dying_worker_are_run_again_once(tmp_path):
    # seed_1 is running when seed_0's worker dies: the pool fails both; seed_1 runs again.
    started = str(tmp_path / "m/setting/seed_1/trace.txt")
    units = make_units(3, {0: {"die": True, "die_once_started": started}, 1: {"in_flight_sleep": 60.0}})
    summary = run_sweep(units, double_or_fail, tmp_path, workers=2, progress=False)
    statuses = {o.run_id: o.status for o in summary.outcomes}
    assert statuses == {"m/setting/seed_0": "failed", "m/setting/seed_1": "done", "m/setting/seed_2": "done"}
    error = (tmp_path / "m/setting/seed_0/error.txt").read_text()
    assert "died without a result: exit code 3" in error, error
    assert attempts(tmp_path / "m/setting/seed_0") == 1, "the run that died is not retried"
    assert attempts(tmp_path / "m/setting/seed_1") == 2 and not (tmp_path / "m/setting/seed_1/error.txt").exists()
    assert summary.results()["m/setting/seed_1"]["value"] == 2


@pytest.mark.slow  # three or four process pools, each spawning workers that import torch
def test_when_the_dead_worker_cannot_be_told_each_run_in_flight_runs_again_alone(tmp_path):
    # seed_0 ends with SIGTERM, as the pool ends the other workers: each of the two is run again on its own
    started = str(tmp_path / "m/setting/seed_1/trace.txt")
    units = make_units(2, {0: {"die": "sigterm", "die_once_started": started}, 1: {"in_flight_sleep": 60.0}})
    summary = run_sweep(units, double_or_fail, tmp_path, workers=2, progress=False)
    assert [o.status for o in summary.outcomes] == ["failed", "done"]
    assert "died without a result: killed by SIGTERM" in (tmp_path / "m/setting/seed_0/error.txt").read_text()
    assert attempts(tmp_path / "m/setting/seed_0") == 2 and attempts(tmp_path / "m/setting/seed_1") == 2


def wait_while_running(process, ready, timeout):
    """Poll ``ready()`` until it holds; fail (with the process's output) if the process ends or ``timeout`` s pass."""
    deadline = time.time() + timeout
    while not ready():
        assert process.poll() is None and time.time() < deadline, process.communicate()
        time.sleep(0.05)


def test_sigkilled_sweep_loses_only_the_run_in_progress(tmp_path):
    """A real crash: the sweep process is SIGKILLed in the middle of a run; the same command then resumes."""
    out = tmp_path / "out"
    script = tmp_path / "sweep_script.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import sys, time
            from pathlib import Path
            from sb3_driqn.experiments.sweep import SweepUnit, run_sweep

            def slow_on_two(unit, run_dir):
                if unit.config["x"] == 2 and not Path({str(tmp_path / "resume")!r}).exists():
                    Path({str(tmp_path / "in_run_2")!r}).touch()
                    time.sleep(120)
                return {{"value": unit.config["x"]}}

            units = [SweepUnit(f"m/s/seed_{{i}}", {{"x": i}}) for i in range(4)]
            summary = run_sweep(units, slow_on_two, {str(out)!r}, progress=False)
            print([o.status for o in summary.outcomes])
            """
        )
    )
    process = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_while_running(process, lambda: (tmp_path / "in_run_2").exists(), timeout=120)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert [unit_state(out / f"m/s/seed_{i}") for i in range(4)] == ["done", "done", "unfinished", "new"]

    (tmp_path / "resume").touch()
    rerun = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert rerun.stdout.strip() == "['skipped', 'skipped', 'done', 'done']"
    assert json.loads((out / "m/s/seed_2/status.json").read_text())["attempt"] == 2


@pytest.mark.parametrize("whom", ["sweep", "group"])
def test_ctrl_c_stops_the_workers_and_leaves_their_runs_unfinished(tmp_path, whom):
    """SIGINT to the sweep process, or to its whole process group as a terminal's Ctrl-C sends it: the sweep stops
    its workers and exits at once; the runs they held stay unfinished. (Once, the pool forgot its workers at
    shutdown: they went on with their runs, and then with the next queued one, until each ended.)"""
    out = tmp_path / "out"
    script = tmp_path / "sweep_script.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import os, signal, time
            from pathlib import Path
            from sb3_driqn.experiments.sweep import SweepUnit, run_sweep

            def long_run(unit, run_dir):
                (Path(run_dir) / "pid").write_text(str(os.getpid()))
                time.sleep(300)
                return {{"value": unit.config["x"]}}

            if __name__ == "__main__":
                # Ctrl-C as in a terminal, even when the tests were started from a background job of a script,
                # which starts its children with SIGINT ignored (then Python sets no KeyboardInterrupt handler)
                signal.signal(signal.SIGINT, signal.default_int_handler)
                units = [SweepUnit(f"m/s/seed_{{i}}", {{"x": i}}) for i in range(3)]
                run_sweep(units, long_run, {str(out)!r}, workers=2, progress=False)
            """
        )
    )
    process = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    pid_files = [out / f"m/s/seed_{i}/pid" for i in range(2)]
    wait_while_running(process, lambda: all(path.is_file() and path.read_text() for path in pid_files), timeout=120)
    workers = [int(path.read_text()) for path in pid_files]
    if whom == "group":
        os.killpg(process.pid, signal.SIGINT)
    else:
        process.send_signal(signal.SIGINT)
    try:
        _, stderr = process.communicate(timeout=60)  # the runs sleep 300 s: only stopping them ends it this soon
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        raise AssertionError("the interrupted sweep did not exit: its workers went on with their runs") from None
    assert b"KeyboardInterrupt" in stderr, stderr
    still_alive = []
    deadline = time.time() + 30
    while any(alive(pid) for pid in workers) and time.time() < deadline:
        time.sleep(0.05)
    for pid in workers:
        if alive(pid):
            still_alive.append(pid)
            os.kill(pid, signal.SIGKILL)
    assert not still_alive, f"worker processes {still_alive} outlived the interrupted sweep"
    assert [unit_state(out / f"m/s/seed_{i}") for i in range(2)] == ["unfinished", "unfinished"]
    assert unit_state(out / "m/s/seed_2") != "done"
    stored = json.loads((out / "sweep.json").read_text())
    assert stored["interrupted"] and stored["done"] == 0


@pytest.mark.slow
def test_ray_backend_runs_each_unit_as_a_task(tmp_path):
    ray = pytest.importorskip("ray")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the test module is not importable by workers
    try:
        units = make_units(3, {1: {"fail": True}})
        init = {"num_cpus": 2, "include_dashboard": False, "log_to_driver": False}
        summary = run_sweep(units, double_or_fail, tmp_path, backend="ray", ray_init_kwargs=init, progress=False)
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert not ray.is_initialized(), "a Ray instance started by the sweep is shut down after it"
    assert [o.status for o in summary.outcomes] == ["done", "failed", "done"]
    results = summary.results()
    assert results["m/setting/seed_2"]["value"] == 4
    assert all(result["pid"] != os.getpid() for result in results.values())
    assert "RuntimeError: boom" in (tmp_path / "m/setting/seed_1/error.txt").read_text()
    assert json.loads((tmp_path / "sweep.json").read_text())["failures"][0]["run_id"] == "m/setting/seed_1"
