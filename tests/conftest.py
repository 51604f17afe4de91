"""Shared pytest fixtures."""
import itertools
import os
import uuid

import pytest

_counter = itertools.count()


@pytest.fixture
def can_channel() -> str:
    """A python-can ``virtual`` channel name of this test's own: virtual buses that share a name
    share queues process-wide, so tests must never reuse one."""
    return f"test-{os.getpid()}-{next(_counter)}-{uuid.uuid4().hex[:6]}"
