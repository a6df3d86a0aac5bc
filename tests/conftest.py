"""Under CI (the CI environment variable set, as .ci/run does), a test that skips is a failure:
a skip there means a tool the tests need (Blender, Node and the validator's or three.js's
node_modules, Chromium, Xvfb, dask) is missing, which is a broken install, not a reason to pass.
Locally, tests still skip when a tool is not installed.

Two skips are not a missing tool and stay skips under CI (ALLOWED_UNDER_CI): meshopt has no wheel
for Python 3.10 (from 3.11 a missing meshopt fails), and a fault test whose bake finished before
the signal it sends could arrive (it tests nothing then, by a race, not an install)."""

from __future__ import annotations

import os
import sys

import pytest

ALLOWED_UNDER_CI = ("the bake finished before the signal",)
if sys.version_info < (3, 11):
    ALLOWED_UNDER_CI += ("meshopt has no wheel for Python 3.10",)


def under_ci() -> bool:
    return bool(os.environ.get("CI"))


def _reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:  # (file, line, "Skipped: reason")
        return str(longrepr[2])
    return str(longrepr)


def _fail_a_skip(report, where: str) -> None:
    reason = _reason(report)
    if any(allowed in reason for allowed in ALLOWED_UNDER_CI):
        return
    report.outcome = "failed"
    report.longrepr = (f"{where} skipped under CI, where every tool the tests need must be installed "
                       f"(CI={os.environ.get('CI')!r}): {reason}")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if under_ci() and report.skipped and not hasattr(report, "wasxfail"):
        _fail_a_skip(report, item.nodeid)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    if under_ci() and report.skipped:  # a module-level importorskip
        _fail_a_skip(report, collector.nodeid)
