"""Shared fixtures. The project's config/ folder is the source of truth for every test."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / "config"


@pytest.fixture
def config_dir() -> Path:
    return CONFIG_DIR
