"""Suite-wide checks."""
from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def nothing_written_into_the_working_folder():
    """No stage may leave files in the folder it was started from (Exudyn, for one, writes
    a solution/ folder there unless told not to)."""
    before = set(os.listdir(os.getcwd()))
    yield
    new = sorted(set(os.listdir(os.getcwd())) - before - {".pytest_cache", ".hypothesis"})
    assert not new, f"the tests left {new} in the working folder {os.getcwd()}"
