"""A pytest plugin (``-p tests.strict_skips``): in CI a skipped test is a failure.

Every consumer the tests import (pycolmap, ray, h5py, rerun-sdk, faiss) is pinned in
scripts/requirements.txt and installed by scripts/test, so in CI a skip can only mean that an
install broke, and the evidence it guards would vanish with exit 0. Set ``CI`` (any value but
``""``, ``0`` or ``false``) to make every skip, at collection or in a test, fail with its reason;
without it (a developer's machine) skips are allowed and ``-rs`` prints each reason.
"""
import os

import pytest


def strict() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def _reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2])
    return str(longrepr)


def _fail(report):
    reason = _reason(report)
    report.outcome = "failed"
    report.longrepr = f"skipped in CI, which runs every test (tests/strict_skips.py): {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    if strict() and report.skipped:
        _fail(report)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if strict() and report.skipped and not hasattr(report, "wasxfail"):
        _fail(report)
