"""Suite-wide guards."""

from __future__ import annotations

import signal

import pytest

# A suite started as a background job of a non-interactive shell (`cmd &` in a script) inherits
# SIGINT ignored, and Python then installs no KeyboardInterrupt handler: start from the state an
# interactive start gives, which the Ctrl-C tests (and their child processes) rely on.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@pytest.fixture(autouse=True)
def _sigint_left_as_found(request):
    """A test must leave SIGINT as Python installs it (handler and signal mask): a leaked
    SIG_IGN or block once made the Ctrl-C tests of the trainer run forever in CI."""
    yield
    handler = signal.getsignal(signal.SIGINT)
    blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    if handler is signal.default_int_handler and not blocked:
        return
    signal.signal(signal.SIGINT, signal.default_int_handler)  # spare the following tests
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    pytest.fail(f"{request.node.nodeid} left SIGINT changed: handler {handler}, blocked {blocked}")
