"""Greedy Actor-Critic and its baselines on the DeepMind Control Suite."""

import signal
import sys


def stopped_while_starting(signum: int, frame: object) -> None:
    """SIGINT's handler while a program imports (a second or two on a CPU): one line, no traceback
    from inside a library's import; nothing is written before the program's own handling."""
    print("gac_dmc: stopped by SIGINT (Ctrl-C) while starting; nothing was written",
          file=sys.stderr, flush=True)
    raise SystemExit(128 + signum)


# `python -m gac_dmc.<program>` imports this package first, with sys.argv[0] still "-m"; an
# ignored SIGINT (a sweep's job) stays ignored.
if sys.argv[:1] == ["-m"] and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, stopped_while_starting)
