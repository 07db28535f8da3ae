"""Child processes that never outlive the launcher that started them."""

from __future__ import annotations

import ctypes
import signal

# looked up here, in the parent: a child forked from a threaded launcher calls it before exec
# and must not take the dynamic loader's lock, which another thread may have held at the fork
_PRCTL = ctypes.CDLL(None, use_errno=True).prctl
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """For ``Popen(preexec_fn=...)``: SIGTERM the child when its parent dies, even of SIGKILL (Linux).

    The signal follows the *thread* that forked the child: start children from one that
    lives as long as they should, such as the main thread.
    """
    _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM)
