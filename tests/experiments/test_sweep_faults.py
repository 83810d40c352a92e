"""Sweeps under faults: a killed or terminated sweep process, two sweeps into one directory, damaged run files, and
a fault-injection run (a worker killed, a result truncated) that must end as an undisturbed sweep does."""

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from process_status import alive

from sb3_driqn.common.dirlock import DirectoryLockedError, lock_directory
from sb3_driqn.experiments import sweep
from sb3_driqn.experiments.sweep import (
    RunFileError,
    RunFileWarning,
    SweepUnit,
    load_results,
    read_run_result,
    run_sweep,
    unit_state,
)


def wait_for(ready, timeout, process=None, what="the condition"):
    """Poll ``ready()``; fail if ``process`` ends first or after ``timeout`` s."""
    deadline = time.time() + timeout
    while not ready():
        if process is not None and process.poll() is not None:
            raise AssertionError(f"the process ended before {what}: {process.communicate()}")
        assert time.time() < deadline, f"{what} did not happen within {timeout} s"
        time.sleep(0.05)


def end_if_alive(pids):
    for pid in pids:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)


# A sweep of three long runs on two workers; with the file `resume` present the runs are instant. With
# `keep_no_pdeathsig`, each run first clears its parent-death signal: only the watchdog thread then guards.
SWEEP_SCRIPT = textwrap.dedent(
    """
    import ctypes, os, signal, sys, time
    from pathlib import Path
    from sb3_driqn.experiments.sweep import SweepUnit, run_sweep

    HERE = Path(__file__).parent

    def long_run(unit, run_dir):
        if (HERE / "watchdog_only").exists():
            ctypes.CDLL(None).prctl(1, 0, 0, 0, 0)  # PR_SET_PDEATHSIG 0: no parent-death signal
        (Path(run_dir) / "pid").write_text(str(os.getpid()))
        if not (HERE / "resume").exists():
            time.sleep(300)
        return {"value": unit.config["x"]}

    if __name__ == "__main__":
        for name in ("SIGTERM", "SIGHUP"):  # as in a terminal, even if the tests run under nohup
            signal.signal(getattr(signal, name), signal.SIG_DFL)
        units = [SweepUnit(f"m/s/seed_{i}", {"x": i}) for i in range(3)]
        summary = run_sweep(units, long_run, sys.argv[1], workers=int(sys.argv[2]), progress=False)
        print([o.status for o in summary.outcomes])
    """
)


def start_sweep(tmp_path, out):
    script = tmp_path / "sweep_script.py"
    script.write_text(SWEEP_SCRIPT)
    process = subprocess.Popen(
        [sys.executable, str(script), str(out), "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    pid_files = [out / f"m/s/seed_{i}/pid" for i in range(2)]
    wait_for(lambda: all(p.is_file() and p.read_text() for p in pid_files), 120, process, "both workers started a run")
    return process, script, [int(p.read_text()) for p in pid_files]


@pytest.mark.parametrize("how", ["SIGTERM", "SIGHUP", "SIGKILL", "SIGKILL-watchdog-only"])
def test_workers_die_with_their_sweep_and_the_runs_resume(tmp_path, how):
    """SIGTERM or SIGHUP to the sweep stops it as Ctrl-C does; after a SIGKILL, which it cannot handle, each worker
    ends by itself (parent-death signal, or the watchdog thread alone). No worker may go on with its run (nor take
    a queued one), and the next sweep finishes every run."""
    out = tmp_path / "out"
    if how.endswith("watchdog-only"):
        (tmp_path / "watchdog_only").touch()
    process, script, workers = start_sweep(tmp_path, out)
    try:
        process.send_signal(getattr(signal, how.split("-")[0]))
        try:
            _, stderr = process.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the sweep did not exit after {how}") from None
        deadline = time.time() + 30
        while any(alive(pid) for pid in workers) and time.time() < deadline:
            time.sleep(0.1)
        assert not [pid for pid in workers if alive(pid)], f"workers outlived the sweep by 30 s after {how}"
    finally:
        end_if_alive(workers)
        if process.poll() is None:
            process.kill()
    assert [unit_state(out / f"m/s/seed_{i}") for i in range(2)] == ["unfinished", "unfinished"]
    assert unit_state(out / "m/s/seed_2") == "new", "no worker may take the queued run"
    if how == "SIGKILL" or how.endswith("watchdog-only"):
        assert process.returncode == -signal.SIGKILL
    else:  # stopped as on Ctrl-C: the summary is written, the exception says why
        assert b"SweepTerminated: the sweep received " + how.encode() in stderr, stderr
        stored = json.loads((out / "sweep.json").read_text())
        assert stored["interrupted"] and stored["done"] == 0 and stored["not_run"] == 3

    (tmp_path / "resume").touch()
    # in the sweep's own process (a pool of spawned workers would take seconds more to start)
    rerun = subprocess.run([sys.executable, str(script), str(out), "1"], capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert rerun.stdout.strip() == "['done', 'done', 'done']"
    assert load_results(out) == {f"m/s/seed_{i}": {"value": i} for i in range(3)}
    if how.startswith("SIGKILL"):  # the dead sweep's lock was taken over, with a warning naming it
        assert f"stale lock of {out}, left by pid {process.pid}" in rerun.stderr


def test_a_second_sweep_into_the_same_directory_is_refused_naming_the_first(tmp_path):
    """Two real processes: while a sweep runs, the same sweep started again into its directory is refused with
    one line naming the first, and touches none of its runs."""
    out = tmp_path / "out"
    process, script, workers = start_sweep(tmp_path, out)
    try:
        second = subprocess.run([sys.executable, str(script), str(out), "2"], capture_output=True, text=True, timeout=120)
        assert second.returncode == 1
        last = second.stderr.strip().splitlines()[-1]
        assert last.startswith(f"sb3_driqn.common.dirlock.DirectoryLockedError: directory {out} is in use by another writer: ")
        assert f"pid {process.pid} on host {os.uname().nodename}" in last and "sweep_script.py" in last
        statuses = [json.loads((out / f"m/s/seed_{i}/status.json").read_text()) for i in range(2)]
        assert [s["attempt"] for s in statuses] == [1, 1] and [s["pid"] for s in statuses] == workers
        assert not (out / "m/s/seed_2").exists()
    finally:
        process.send_signal(signal.SIGTERM)
        process.communicate(timeout=60)
        end_if_alive(workers)


def test_a_held_lock_refuses_the_sweep_before_anything_is_written(tmp_path):
    with lock_directory(tmp_path / "out"):
        # re-entrant in one process: a sweep inside the holder's own block may write
        summary = run_sweep([SweepUnit("a", {"x": 1})], double, tmp_path / "out", progress=False)
        assert summary.complete
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from sb3_driqn.common.dirlock import lock_directory\n"
            f"with lock_directory({str(tmp_path / 'out')!r}):\n    print('held', flush=True); time.sleep(120)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(DirectoryLockedError, match=f"is in use by another writer: pid {holder.pid} on host"):
            run_sweep([SweepUnit("b", {"x": 2})], double, tmp_path / "out", progress=False)
        assert not (tmp_path / "out/b").exists()
    finally:
        holder.kill()
        holder.wait()


def double(unit, run_dir):
    return {"value": 2 * unit.config["x"], "name": unit.run_id}


def two_finished_runs(out):
    units = [SweepUnit(f"m/s/seed_{i}", {"x": i}) for i in range(2)]
    run_sweep(units, double, out, progress=False)
    return units


def truncate(path):
    text = path.read_text()
    path.write_text(text[: len(text) // 2])


# Issue 36, "Why" item 5, for the files the sweep reads: what each damage is called, file and problem.
DAMAGED_FILES = [
    ("unit.json", "null", "unit.json: holds null, not a run unit"),
    ("unit.json", "[]", "unit.json: holds an empty list, not a run unit"),
    ("unit.json", "{}", "unit.json: holds an empty object, not a run unit"),
    ("unit.json", truncate, "unit.json: is not valid JSON (.*); it may be truncated"),
    ("result.json", "null", r"result.json: holds null, but the run returned an object \(according to its done marker\)"),
    ("result.json", "[]", r"result.json: holds an empty list, not a run result \(an object, or null\)"),
    ("result.json", "{}", "result.json: holds an empty object without the keys 'name', 'value' that the run returned"),
    ("result.json", truncate, r"result.json: is not valid JSON \(Unterminated string .*\); it may be truncated"),
    ("result.json", "", r"result.json: is empty \(truncated\?\)"),
    ("result.json", None, "result.json: is missing, although the run's done marker says that it finished"),
    ("done", "{", r"done: is not valid JSON \(.*\); it may be truncated"),
    ("done", "[]", "done: holds an empty list, not a completion marker"),
]


@pytest.mark.parametrize(
    "name, damage, problem", DAMAGED_FILES, ids=[f"{name}={getattr(d, '__name__', repr(d))}" for name, d, _ in DAMAGED_FILES]
)
def test_a_damaged_run_file_is_named_left_out_and_the_run_is_redone(tmp_path, name, damage, problem):
    out = tmp_path / "out"
    units = two_finished_runs(out)
    run_dir, path = out / "m/s/seed_0", out / "m/s/seed_0" / name
    expected = {"m/s/seed_0": {"value": 0, "name": "m/s/seed_0"}, "m/s/seed_1": {"value": 2, "name": "m/s/seed_1"}}
    if damage is None:
        path.unlink()
    elif callable(damage):
        damage(path)
    else:
        path.write_text(damage)
    pattern = "^" + re.escape(f"{out / 'm/s/seed_0'}/") + problem

    # a reader for tables and reports: one line naming the file, a ValueError for the CLI
    with pytest.raises(RunFileError, match=pattern) as caught:
        read_run_result(run_dir)
    assert "\n" not in str(caught.value) and caught.value.path == path and isinstance(caught.value, ValueError)
    # load_results leaves the run out, but says so: a warning, and the run in its `skipped` list
    with pytest.warns(RunFileWarning, match=pattern):
        loaded = load_results(out)
    assert loaded == {"m/s/seed_1": expected["m/s/seed_1"]}
    assert list(loaded.skipped) == [str(run_dir)] and loaded.skipped[str(run_dir)] == str(caught.value)

    # the sweep runs it again (with a warning naming the file), and keeps the damaged file beside
    with pytest.warns(RunFileWarning, match=pattern + r".*; run 'm/s/seed_0' is run again"):
        summary = run_sweep(units, double, out, progress=False)
    assert [o.status for o in summary.outcomes] == ["done", "skipped"]
    assert summary.results() == expected
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_results(out) == expected and read_run_result(run_dir) == expected["m/s/seed_0"]
    if damage is not None:
        assert (run_dir / f"{name}.damaged").is_file()


def test_a_damaged_unit_file_of_an_unfinished_run_is_set_aside_and_the_run_restarted(tmp_path):
    out = tmp_path / "out"
    (out / "m/s/seed_0").mkdir(parents=True)
    (out / "m/s/seed_0/unit.json").write_text("null")
    (out / "m/s/seed_0/status.json").write_text('{"state": "running"}')  # no attempt: damaged too
    with pytest.warns(RunFileWarning) as caught:
        summary = run_sweep([SweepUnit("m/s/seed_0", {"x": 3})], double, out, progress=False)
    messages = [str(w.message) for w in caught]
    assert any(m.startswith(f"{out}/m/s/seed_0/unit.json: holds null") and "is run again" in m for m in messages)
    assert any(m.startswith(f"{out}/m/s/seed_0/status.json: has attempt None") for m in messages), messages
    assert summary.results() == {"m/s/seed_0": {"value": 6, "name": "m/s/seed_0"}}
    assert json.loads((out / "m/s/seed_0/status.json").read_text())["attempt"] == 1


def test_markers_of_older_sweeps_still_count_and_a_validator_refuses_what_they_cannot(tmp_path):
    """Markers written before they recorded the result's shape hold a time or nothing: their runs still count, with
    the type of the result checked; a caller's validator catches what the marker cannot (an emptied record)."""
    out = tmp_path / "out"
    units = two_finished_runs(out)
    (out / "m/s/seed_0/done").write_text(f"{time.time()}\n")  # the finishing time alone
    (out / "m/s/seed_1/done").write_text("")  # or an empty file, as tests and older tools wrote it
    assert set(load_results(out)) == {"m/s/seed_0", "m/s/seed_1"}
    (out / "m/s/seed_0/result.json").write_text("{}")

    def needs_value(result):
        if not isinstance(result, dict) or "value" not in result:
            raise ValueError("has no 'value'")

    assert read_run_result(out / "m/s/seed_0") == {}
    with pytest.raises(RunFileError, match=r"seed_0/result.json: has no 'value'$"):
        read_run_result(out / "m/s/seed_0", validate=needs_value)
    with pytest.warns(RunFileWarning, match="has no 'value'"):
        assert set(load_results(out, validate=needs_value)) == {"m/s/seed_1"}
    (out / "m/s/seed_1/result.json").write_text("[1]")
    with pytest.raises(RunFileError, match=r"seed_1/result.json: holds a list, not a run result"):
        read_run_result(out / "m/s/seed_1")
    with pytest.warns(RunFileWarning):
        summary = run_sweep(units, double, out, progress=False, validate_result=needs_value)
    assert [o.status for o in summary.outcomes] == ["done", "done"]
    assert load_results(out) == {f"m/s/seed_{i}": {"value": 2 * i, "name": f"m/s/seed_{i}"} for i in range(2)}
    # a reader of a run that did not finish says so
    (out / "m/s/seed_1/done").unlink()
    with pytest.raises(RunFileError, match="seed_1/done: is missing: the run has not finished"):
        read_run_result(out / "m/s/seed_1")


def test_load_results_lists_directories_that_claim_another_runs_id(tmp_path):
    out = tmp_path / "out"
    two_finished_runs(out)
    unit = json.loads((out / "m/s/seed_1/unit.json").read_text())
    unit["run_id"] = "m/s/seed_0"
    (out / "m/s/seed_1/unit.json").write_text(json.dumps(unit))
    with pytest.warns(RunFileWarning, match="seed_1/unit.json: names run 'm/s/seed_0', which is not this directory"):
        loaded = load_results(out)
    assert set(loaded) == {"m/s/seed_0"} and list(loaded.skipped) == [str(out / "m/s/seed_1")]


# ---------------------------------------------------------------------------------------------------------------
# Fault injection: a tiny sweep, one worker killed in the middle of its run and one finished result truncated,
# then the same sweep again; the results must equal those of an undisturbed sweep.

STEPS = 12


def random_walk(unit, run_dir):
    """A cheap run that checkpoints its state after every step and resumes from it, as a training run does."""
    checkpoint = run_dir / "checkpoint.json"
    if checkpoint.is_file():
        state = json.loads(checkpoint.read_text())
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng"]
        step, position = state["step"], state["position"]
    else:
        rng, step, position = np.random.default_rng(unit.config["seed"]), 0, 0.0
    while step < STEPS:
        position += float(rng.normal())
        step += 1
        sweep.atomic_write_json(checkpoint, {"step": step, "position": position, "rng": rng.bit_generator.state})
        if unit.config["victim"] and step == STEPS // 2 and Path(unit.config["gate"]).exists():
            (run_dir / "pid").write_text(str(os.getpid()))
            time.sleep(300)  # killed here
    return {"position": position, "seed": unit.config["seed"]}


def fault_units(gate):
    return [SweepUnit(f"walk/seed_{i}", {"seed": i, "victim": i == 1, "gate": str(gate)}) for i in range(4)]


def kill_when_paused(pid_file, killed):
    deadline = time.time() + 120
    while time.time() < deadline:
        if pid_file.is_file() and pid_file.read_text():
            os.kill(int(pid_file.read_text()), signal.SIGKILL)
            killed.append(int(pid_file.read_text()))
            return
        time.sleep(0.02)


def test_fault_injection_a_killed_worker_and_a_truncated_result_end_as_an_undisturbed_sweep(tmp_path):
    gate = tmp_path / "kill_the_victim"  # while it exists, the victim pauses mid-run to be killed
    units = fault_units(gate)
    undisturbed = run_sweep(units, random_walk, tmp_path / "calm", progress=False)
    assert undisturbed.complete

    out = tmp_path / "faults"
    killed = []
    killer = threading.Thread(target=kill_when_paused, args=(out / "walk/seed_1/pid", killed), daemon=True)
    killer.start()
    gate.touch()
    first = run_sweep(units, random_walk, out, workers=2, progress=False)
    killer.join(timeout=5)
    assert killed, "the victim's worker was never killed"
    statuses = {o.run_id: o.status for o in first.outcomes}
    assert statuses["walk/seed_1"] == "failed" and "killed by SIGKILL" in (out / "walk/seed_1/error.txt").read_text()
    assert json.loads((out / "walk/seed_1/checkpoint.json").read_text())["step"] == STEPS // 2
    finished = [run_id for run_id, status in statuses.items() if status == "done"]
    assert len(finished) == 3, statuses
    truncate(out / "walk/seed_2/result.json")

    gate.unlink()
    with pytest.warns(RunFileWarning, match="walk/seed_2/result.json: is not valid JSON"):
        final = run_sweep(units, random_walk, out, workers=2, progress=False)
    assert {o.run_id: o.status for o in final.outcomes} == {
        "walk/seed_0": "skipped",
        "walk/seed_1": "done",
        "walk/seed_2": "done",
        "walk/seed_3": "skipped",
    }
    assert final.complete and final.results() == undisturbed.results()
    assert load_results(out) == load_results(tmp_path / "calm")
    stored, calm = json.loads((out / "sweep.json").read_text()), json.loads((tmp_path / "calm/sweep.json").read_text())
    assert (stored["total"], stored["complete"], stored["failed"]) == (calm["total"], calm["complete"], calm["failed"])


RAY_SWEEP_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys, time
    from pathlib import Path
    from sb3_driqn.experiments.sweep import SweepUnit, run_sweep

    def long_run(unit, run_dir):
        (Path(run_dir) / "pid").write_text(str(os.getpid()))
        time.sleep(300)
        return {"value": unit.config["x"]}

    if __name__ == "__main__":
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        units = [SweepUnit(f"m/s/seed_{i}", {"x": i}) for i in range(2)]
        init = {"num_cpus": 2, "include_dashboard": False, "log_to_driver": False}
        run_sweep(units, long_run, sys.argv[1], backend="ray", ray_init_kwargs=init, progress=False)
    """
)


@pytest.mark.slow  # starts a local Ray instance
def test_sigterm_to_a_ray_sweep_shuts_down_the_ray_instance_it_started(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    script = tmp_path / "ray_sweep.py"
    script.write_text(RAY_SWEEP_SCRIPT)
    process = subprocess.Popen(
        [sys.executable, str(script), str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    pid_files = [out / f"m/s/seed_{i}/pid" for i in range(2)]
    try:
        wait_for(lambda: all(p.is_file() and p.read_text() for p in pid_files), 180, process, "both Ray tasks started")
        tasks = [int(p.read_text()) for p in pid_files]
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=90)
        deadline = time.time() + 30
        while any(alive(pid) for pid in tasks) and time.time() < deadline:
            time.sleep(0.1)
        assert not [pid for pid in tasks if alive(pid)], "Ray task workers outlived the terminated sweep"
        assert b"SweepTerminated: the sweep received SIGTERM" in stderr, stderr[-3000:]
        assert [unit_state(out / f"m/s/seed_{i}") for i in range(2)] == ["unfinished", "unfinished"]
        assert json.loads((out / "sweep.json").read_text())["interrupted"]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        end_if_alive([int(p.read_text()) for p in pid_files if p.is_file() and p.read_text()])


@pytest.mark.slow  # starts a local Ray instance
@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="the orphan guard reads /proc (Linux)")
def test_sigkill_to_a_ray_sweep_leaves_no_ray_process_behind(tmp_path):
    """A killed driver runs no code: the orphan guard ends what Ray started (its agents rename themselves and
    would stay), and the runs stay unfinished."""
    pytest.importorskip("ray")
    from sb3_driqn.common.orphan_guard import descendants

    out = tmp_path / "out"
    script = tmp_path / "ray_sweep.py"
    script.write_text(RAY_SWEEP_SCRIPT)
    process = subprocess.Popen(
        [sys.executable, str(script), str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    pid_files = [out / f"m/s/seed_{i}/pid" for i in range(2)]
    started: dict[int, int] = {}
    try:
        wait_for(lambda: all(p.is_file() and p.read_text() for p in pid_files), 180, process, "both Ray tasks started")
        time.sleep(2.0)  # the guard's next look sees the task workers too
        started = descendants(process.pid)
        assert len(started) > 3, started  # the guard, the GCS, the raylet, the agents, the workers
        process.kill()
        process.wait()
        deadline = time.time() + 30
        while [pid for pid in started if alive(pid)] and time.time() < deadline:
            time.sleep(0.2)
        left = [pid for pid in started if alive(pid)]
        assert not left, f"processes of the killed Ray sweep still alive after 30 s: {left}"
        assert [unit_state(out / f"m/s/seed_{i}") for i in range(2)] == ["unfinished", "unfinished"]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        end_if_alive([pid for pid in started if alive(pid)])


def test_reproduce_into_a_directory_in_use_is_refused_with_one_line(tmp_path, capsys):
    """The command line: a second `reproduce` on one --output gets one line naming the first, exit status 2."""
    from sb3_driqn.cli import main

    out = tmp_path / "results"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from sb3_driqn.common.dirlock import lock_directory\n"
            f"with lock_directory({str(out / 'runs')!r}):\n    print('held', flush=True); time.sleep(120)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        argv = ["reproduce", "--table", "1", "--levels", "0.6", "--methods", "DQN", "--seeds", "1"]
        status = main([*argv, "--timesteps", "100", "--output", str(out), "--no-progress", "--no-figures"])
    finally:
        holder.kill()
        holder.wait()
    stderr = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(stderr) == 1, stderr
    assert stderr[0].startswith(f"sb3-driqn reproduce: error: directory {out / 'runs'} is in use by another writer: ")
    assert f"pid {holder.pid} on host" in stderr[0]
    assert not list((out / "runs").glob("*/*/seed_*")), "no run may start"
