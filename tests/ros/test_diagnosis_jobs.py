"""The diagnosis node's job queue and fusion window alone (mfdi_ros.diagnosis_jobs: no rclpy,
no node): newest first, skips counted, fused backlog, each outcome counted once."""
from __future__ import annotations

import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from mfdi_ros.diagnosis_jobs import MAX_QUEUE_DEPTH, DiagnosisJobs


class _Log:
    def __init__(self):
        self.debug_lines, self.warning_lines = [], []

    def debug(self, message):
        self.debug_lines.append(message)

    def warning(self, message):
        self.warning_lines.append(message)


class _Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def _values(mid, n=5):
    return np.full(n, float(mid))


def _balanced(c):
    return c["received"] == (c["rejected"] + c["diagnosed"] + c["failed"] + c["skipped"]
                             + c["queued"] + c["in_progress"])


def test_the_module_needs_no_rclpy():
    code = ("import sys, mfdi_ros.diagnosis_jobs, mfdi_ros.raw_currents, mfdi_core.fdi.alarm; "
            "sys.exit(int(any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules)))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0


def test_a_full_queue_skips_its_oldest_waiting_job_never_the_one_in_progress():
    log = _Log()
    jobs = DiagnosisJobs(depth=1, log=log)
    stop = threading.Event()
    jobs.put(1, _values(1))
    first = jobs.take(stop)
    assert first.manoeuvre_id == 1 and first.rows == (1,) and jobs.busy == 1
    for mid in (2, 3, 4):
        jobs.put(mid, _values(mid))
        assert _balanced(jobs.counters())
    jobs.reject()
    c = jobs.counters()
    assert c["queued_ids"] == [4] and c["busy_id"] == 1 and c["in_progress"] == 1
    assert (c["received"], c["rejected"], c["skipped"], c["last_skipped_id"]) == (5, 1, 2, 3)
    assert _balanced(c)
    assert log.debug_lines == ["manoeuvre 2 skipped (manoeuvre 3 arrived, queue full)",
                               "manoeuvre 3 skipped (manoeuvre 4 arrived, queue full)"]
    jobs.done(True, first)
    nxt = jobs.take(stop)
    np.testing.assert_array_equal(nxt.values, _values(4))  # fuse 1: the manoeuvre's own row
    jobs.done(False, nxt)
    c = jobs.counters()
    assert (c["diagnosed"], c["failed"], c["in_progress"], c["queued"]) == (1, 1, 0, 0)
    assert _balanced(c)


def test_fused_windows_carry_the_skipped_backlog():
    """depth 2, fuse 3: five arrive behind the one in progress; the two newest wait, the three
    oldest are skipped and two of them enter the fused window of the next diagnosis."""
    jobs = DiagnosisJobs(depth=2, fuse=3)
    stop = threading.Event()
    jobs.put(201, _values(201))
    busy = jobs.take(stop)
    for mid in range(202, 207):
        jobs.put(mid, _values(mid))
    c = jobs.counters()
    assert c["queued_ids"] == [205, 206] and c["skipped"] == 3 and c["last_skipped_id"] == 204
    jobs.done(True, busy)
    job = jobs.take(stop)
    assert job.manoeuvre_id == 205 and job.rows == (203, 204, 205)
    np.testing.assert_array_equal(job.values, np.array([_values(i) for i in job.rows]))
    assert jobs.counters()["skipped_fused"] == 2  # 203 and 204, skipped but diagnosed here
    jobs.done(True, job)
    job = jobs.take(stop)
    assert job.rows == (204, 205, 206)
    assert jobs.counters()["skipped_fused"] == 2  # 204 is counted once
    jobs.done(True, job)
    c = jobs.counters()
    assert _balanced(c) and (c["diagnosed"], c["skipped"]) == (3, 3)
    assert jobs.window_ids() == [204, 205, 206]


def test_a_shorter_window_applies_from_the_next_manoeuvre():
    jobs = DiagnosisJobs(depth=4, fuse=3)
    for mid in (1, 2, 3):
        jobs.put(mid, _values(mid))
    jobs.set_fuse(1)
    job = jobs.put(4, _values(4))
    assert job.rows == (4,) and job.values.ndim == 1
    with pytest.raises(ValueError, match="fuse"):
        jobs.set_fuse(0)


def test_lowering_the_depth_skips_and_counts_now():
    log = _Log()
    jobs = DiagnosisJobs(depth=3, log=log)
    for mid in (7, 8, 9):
        jobs.put(mid, _values(mid))
    jobs.set_depth(1)
    c = jobs.counters()
    assert c["queued_ids"] == [9] and c["skipped"] == 2 and c["last_skipped_id"] == 8
    assert log.debug_lines[-1] == "manoeuvre 8 skipped (queue_depth was lowered, queue full)"
    for bad in (0, MAX_QUEUE_DEPTH + 1):
        with pytest.raises(ValueError, match="depth"):
            jobs.set_depth(bad)
    assert jobs.depth == 1 and jobs.counters()["queued_ids"] == [9]  # nothing lost


def test_skips_are_summed_up_at_most_every_period():
    log, clock = _Log(), _Clock()
    jobs = DiagnosisJobs(depth=1, skip_log_period_s=10.0, log=log, clock=clock)
    for mid in (1, 2, 3):
        jobs.put(mid, _values(mid))
    # the first skip is reported at once, the next one waits for the period
    assert len(log.warning_lines) == 1 and log.warning_lines[0].startswith("1 manoeuvre(s)")
    assert jobs.last_skip_t == clock.t
    clock.t += 9.0
    jobs.log_skips()
    assert len(log.warning_lines) == 1
    clock.t += 1.0
    jobs.log_skips()
    assert len(log.warning_lines) == 2
    assert log.warning_lines[1] == ("1 manoeuvre(s) skipped since the last report, the last 2 "
                                    "(queue full, queue_depth 1: the diagnosis is slower than "
                                    "the manoeuvre rate); 2 skipped of 3 received")
    jobs.log_skips()
    assert len(log.warning_lines) == 2  # nothing new to report
    jobs.set_skip_log_period(0.0)
    jobs.put(4, _values(4))
    assert len(log.warning_lines) == 3 and log.warning_lines[2].startswith("1 manoeuvre(s)")


def test_an_outcome_outside_the_queue_is_counted_once_and_leaves_the_busy_job():
    jobs = DiagnosisJobs()
    jobs.put(1, _values(1))
    job = jobs.take(threading.Event())
    jobs.done(True)  # a direct diagnosis while job 1 runs
    c = jobs.counters()
    assert c["diagnosed"] == 1 and c["busy_id"] == 1
    jobs.done(False, job)
    c = jobs.counters()
    assert (c["diagnosed"], c["failed"], c["busy_id"]) == (1, 1, None)


def test_take_returns_none_once_stopped_and_wake_ends_the_wait():
    jobs = DiagnosisJobs()
    stop = threading.Event()
    got = []
    worker = threading.Thread(target=lambda: got.append(jobs.take(stop, poll_s=3600.0)))
    worker.start()
    stop.set()
    jobs.wake()
    worker.join(timeout=60.0)
    assert not worker.is_alive() and got == [None]
    jobs.put(1, _values(1))
    assert jobs.take(stop) is None and jobs.counters()["queued_ids"] == [1]
