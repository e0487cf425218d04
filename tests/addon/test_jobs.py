"""addon/jobs.py: the in-place path of the long operators and the worker job, outside any operator."""

import pytest
from epipole_helpers import Reports, addon_module


@pytest.fixture
def jobs(fresh):
    return addon_module("jobs")


def test_run_in_place_returns_the_result_and_reports_progress(jobs, fresh):
    seen = []

    def work(progress):
        for f in (0.25, 0.5, 1.0):
            progress(f, "step")
            seen.append(f)
        return "done"

    op = Reports()
    assert jobs.run_in_place(op, fresh.context, "bake", work) == "done"
    assert seen == [0.25, 0.5, 1.0] and op.reports == []


def test_run_in_place_reports_errors_by_message_and_never_raises(jobs, fresh):
    errors = addon_module("errors")
    op = Reports()
    assert jobs.run_in_place(op, fresh.context, "bake", lambda p: (_ for _ in ()).throw(
        errors.EpipoleError("photo 'a.jpg': its file is missing"))) is None
    assert op.reports == [("ERROR", "photo 'a.jpg': its file is missing")]
    op = Reports()
    assert jobs.run_in_place(op, fresh.context, "panorama", lambda p: 1 / 0) is None
    assert op.reports == [("ERROR", "the panorama failed unexpectedly: ZeroDivisionError: division by zero")]


def test_worker_job_hands_an_unexpected_error_to_the_main_thread(jobs, fresh):
    job = jobs.WorkerJob(lambda progress, cancel: {}["missing"])
    job.start()
    job.wait(30)
    op = Reports()
    assert job.failed(op, "solve") == {"CANCELLED"}
    assert op.reports == [("ERROR", "the solve failed unexpectedly: KeyError: 'missing'")]
