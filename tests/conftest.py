"""Shared fixtures: the repository's cases and the paper's published tables."""

from pathlib import Path

import pytest

from cotton_calib import CASES


@pytest.fixture(scope="session")
def paper_case_dir() -> Path:
    return CASES / "liang2022"


@pytest.fixture(scope="session")
def tiny_case_dir() -> Path:
    return CASES / "tiny"
