"""Fixtures for every test folder: the fake datasets of tests/data/make_fake_datasets.py, made once per session,
and scripts (benchmarks, generators) loaded as modules."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_TESTS = Path(__file__).resolve().parent


def _load_script(path: Path):
    """A script outside the packages (no ``__init__`` beside it) as a module named after its file."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def load_script():
    return _load_script


@pytest.fixture(scope="session")
def fake_module():
    return _load_script(_TESTS / "data" / "make_fake_datasets.py")


@pytest.fixture(scope="session")
def fake_root(tmp_path_factory, fake_module) -> Path:
    """A read-only-by-convention tree shared by the tests that only read it."""
    return fake_module.make_all(tmp_path_factory.mktemp("fake_data"))


@pytest.fixture
def fresh_root(tmp_path, fake_module) -> Path:
    """A private copy for the tests that break files."""
    return fake_module.make_all(tmp_path / "data")
