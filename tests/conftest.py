"""Settings every test shares: apps built in process run the torch forward (tests/servers.py
says why), unless a test names a backend."""

import os

from tests.servers import TEST_BACKEND

os.environ.setdefault("SEERL_BACKEND", TEST_BACKEND)
