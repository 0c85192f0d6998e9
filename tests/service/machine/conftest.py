import pytest

from service.logs import configure_logging


@pytest.fixture(autouse=True, scope="module")
def quiet_logs():
    # The fuzz test makes ~10^4 writes; rendering a log line for each would dominate its time.
    configure_logging(level="WARNING")
    yield
    configure_logging(level="INFO")
