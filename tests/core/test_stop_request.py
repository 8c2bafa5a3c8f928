"""A Ctrl-C / SIGTERM that a C callback drops (cffi prints and discards the handler's exception) is
still honoured at the next check point (sampo.core.stop_request)."""

from __future__ import annotations

import contextlib
import signal

import pytest

from sampo.core import stop_request


def _swallowed(signum: int) -> None:
    with contextlib.suppress(KeyboardInterrupt):  # what cffi does inside its callback
        stop_request.on_signal(signum, None)


@pytest.mark.parametrize(
    "signum,kind",
    [(signal.SIGTERM, stop_request.Terminated), (signal.SIGINT, KeyboardInterrupt)],
)
def test_a_swallowed_signal_is_raised_at_the_next_check(signum, kind):
    stop_request.clear()
    stop_request.raise_if_requested()  # nothing recorded: nothing raised
    _swallowed(signum)
    with pytest.raises(kind) as caught:
        stop_request.raise_if_requested()
    assert isinstance(caught.value, stop_request.Terminated) == (signum == signal.SIGTERM)
    stop_request.clear()
    stop_request.raise_if_requested()
