"""Small helpers shared by test modules (imported as ``from helpers import ...``)."""
from __future__ import annotations

import signal
from contextlib import contextmanager


@contextmanager
def time_limit(seconds: int):
    """Fail (not hang) when the body runs longer than ``seconds`` (SIGALRM, main thread)."""
    def expired(signum, frame):
        raise AssertionError(f"did not finish within {seconds} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
