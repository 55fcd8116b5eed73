"""Shared fixtures. Tests use a private cache folder so they never trust a user's cache."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
SHARED_DATA = SHARED / "data"

os.environ.setdefault("IBRUSH_CACHE", str(Path(__file__).resolve().parents[1] / ".cache" / "test-cache"))


def shared_file(*parts) -> Path:
    """A file under ../shared/data, or skip the test cleanly where it is absent (users lack it)."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"{p} is not present (../shared is only on the project's machines)")
    return p


@pytest.fixture(scope="session")
def sphere_scene():
    from ibrush.scene import load_scene

    return load_scene("builtin:sphere")
