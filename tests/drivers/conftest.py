"""Shared fixtures of the driver tests, and the order the whole suite runs in."""

from __future__ import annotations

from pathlib import Path

import pytest

from autopilot.configfiles import PROJECT_CONFIGS

#: the simulated length of the shortened seed path 1 the two-process tests fly
SHORT_DURATION_S = 15.0

#: the test files that take longest (their process flights), longest first. ``make test``
#: hands whole files to two processes (pytest-xdist ``--dist loadfile``) in collection order:
#: these start first, so that no long file is left running alone at the end
SLOWEST_FILES = (
    "tests/drivers/test_deployable_pilot.py",
    "tests/drivers/test_mavproxy.py",
    "tests/sitl/test_campaign.py",
    "tests/drivers/test_swarm_run.py",
    "tests/drivers/test_sitl_two_process.py",
    "tests/drivers/test_flood.py",
    "tests/drivers/test_can_sitl.py",
    "tests/drivers/test_kill_durability.py",
    "tests/sitl/test_swarm_campaign.py",
    "tests/drivers/test_pilot_gcs.py",
    "tests/drivers/test_mavsdk.py",
)


def pytest_collection_modifyitems(session, config, items) -> None:
    """The whole session's tests with ``SLOWEST_FILES`` first, in that order; the rest as
    collected (a stable sort, the same on every worker)."""
    rank = {name: k for k, name in enumerate(SLOWEST_FILES)}
    root = Path(str(config.rootpath))

    def key(item) -> int:
        try:
            name = Path(str(item.path)).relative_to(root).as_posix()
        except ValueError:
            return len(rank)
        return rank.get(name, len(rank))

    items.sort(key=key)


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory) -> Path:
    """seed-path1-t200 shortened to SHORT_DURATION_S, as a file the processes can load."""
    text = (PROJECT_CONFIGS / "scenarios" / "seed-path1-t200.toml").read_text()
    assert "duration_s = 100.0" in text and "transient_s = 30.0" in text
    path = tmp_path_factory.mktemp("scenario") / "seed-path1-t200-short.toml"
    path.write_text(text.replace("duration_s = 100.0", f"duration_s = {SHORT_DURATION_S}").replace("transient_s = 30.0", "transient_s = 5.0"))
    return path
