"""Test hook: with `GAC_DMC_KILL_AT=<point>` the trainer or evaluator SIGKILLs itself at that point
(`<point>@TERM` or `<point>@INT`: sends itself SIGTERM or SIGINT there, which its handler acts on
as on any other).

Fault tests then kill at the same moment on a busy machine as on an idle one. The points are listed
in WORKSPACE.md. Unset (every real run), `ARMED` is False and a kill point is one comparison.
"""

from __future__ import annotations

import os
import signal

_SIGNALS = {"": signal.SIGKILL, "TERM": signal.SIGTERM, "INT": signal.SIGINT}
_POINT, _, _NAME = (os.environ.get("GAC_DMC_KILL_AT") or "").partition("@")
if _NAME not in _SIGNALS:  # checked at import: a misspelt hook fails at once, not at its point
    raise SystemExit(f"GAC_DMC_KILL_AT={_POINT}@{_NAME}: the signal after '@' is TERM or INT, "
                     f"or leave '@' out for SIGKILL")
ARMED = bool(_POINT)


def kill_at(*parts: object) -> None:
    """Dies as `kill -9` would, with no cleanup (or, armed with @TERM or @INT, gets the signal of
    a `kill` or a Ctrl-C), when `parts` joined by ':' name the armed point."""
    if ARMED and ":".join(map(str, parts)) == _POINT:
        os.kill(os.getpid(), _SIGNALS[_NAME])
