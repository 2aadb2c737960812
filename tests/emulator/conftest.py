import pytest

from emulator import Scenario


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return Scenario.default()
