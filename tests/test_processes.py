"""toolbox.studies.processes: how many processes a map of work items takes."""
from __future__ import annotations


def test_fork_jobs_takes_the_request_or_the_cores_and_never_more_than_the_items(monkeypatch):
    from toolbox.studies.processes import fork_jobs

    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    monkeypatch.setattr("os.cpu_count", lambda: 64)  # the machine's; the process may use 4 of them
    assert fork_jobs(0, 6) == 4 and fork_jobs(0, 2) == 2 and fork_jobs(3, 6) == 3 and fork_jobs(8, 5) == 5
    assert fork_jobs(1, 6) == 1 and fork_jobs(0, 0) == 1
    monkeypatch.delattr("os.sched_getaffinity", raising=False)  # a system without affinity masks
    monkeypatch.setattr("os.cpu_count", lambda: 4)
    assert fork_jobs(0, 6) == 4
    monkeypatch.setattr("os.cpu_count", lambda: None)
    assert fork_jobs(0, 6) == 1
