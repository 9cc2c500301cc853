"""Command-line parsing shared by the entry points: bad flags end in one line, not a traceback."""

from __future__ import annotations

import collections
import itertools
import os
import signal
import sys
from typing import Callable

from absl import app, flags, logging

from gac_dmc import stopped_while_starting
from gac_dmc.gl import GLConfigError


def refuse_repeated_tuple_overrides(argv: list[str], flag_values: flags.FlagValues) -> None:
    """A tuple field given twice is refused: ml_collections would join the values, turning
    (32, 32) and (16,) into (32, 32, 16), and an empty tuple would add nothing."""
    names = collections.Counter(arg.lstrip("-").split("=", 1)[0]
                                for arg in itertools.takewhile(lambda a: a != "--", argv[1:])
                                if arg.startswith(("--config.", "-config.")))
    for name, count in sorted(names.items()):
        if count > 1 and name in flag_values and isinstance(flag_values[name], flags.MultiFlag):
            raise ValueError(f"--{name} is given {count} times; give a tuple field once, "
                             f"with all its values: --{name}=32,32 or --{name}='(16,)'")


def flag_argument(argv: list[str], name: str) -> str | None:
    """The value given to --name on a command line (as --name=v or --name v; the last one wins,
    as absl takes it), or None."""
    value = None
    args = list(itertools.takewhile(lambda a: a != "--", argv[1:]))
    for i, arg in enumerate(args):
        flag, eq, rest = arg.lstrip("-").partition("=")
        if arg.startswith("-") and flag == name:
            value = rest if eq else (args[i + 1] if i + 1 < len(args) else None)
    return value


def error_text(e: BaseException) -> str:
    """An exception's message as one plain line. ml_collections wraps a KeyError, whose str() is
    the repr of its message (escaped quotes, a literal \\n), in an AttributeError, and gives a
    config file's error with its whole traceback: that becomes the error and the file's line."""
    while e.args and isinstance(e.args[0], BaseException):
        e = e.args[0]
    text = e.args[0] if isinstance(e, KeyError) and e.args and isinstance(e.args[0], str) \
        else str(e)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    head, raised, _ = (lines[0].partition(": Error whilst parsing config file") if lines
                       else ("", "", ""))
    if raised:  # ml_collections puts the config file's whole traceback into its message
        path = head.partition("--config=")[2].partition(":")[0]
        frames = [line.split(", in ")[0] for line in lines if line.startswith(f'File "{path}"')]
        where = f" ({frames[-1]})" if path and frames else ""
        return f"{head}: the config file raised {lines[-1]}{where}"
    return "; ".join(lines)


def unknown_field_message(e: BaseException) -> str:
    """One line naming the unknown field and ml_collections' suggestion, if it made one."""
    field, _, suggestion = error_text(e).partition("; ")
    hint = f" ({suggestion[0].lower()}{suggestion[1:]})" if suggestion else ""
    return (f"unknown config field {field} in the --config.<field> overrides{hint}; see "
            "gac_dmc/config.py for the fields")


def one_line_flags_parser(prog: str) -> Callable[[list[str]], list[str]]:
    """An absl flags_parser that turns any flag or config-override error into one line."""

    def parse(argv: list[str]) -> list[str]:
        try:
            rest = flags.FLAGS(argv)
            refuse_repeated_tuple_overrides(argv, flags.FLAGS)
            return rest
        except (AttributeError, KeyError) as e:  # ml_collections: --config.<field> names no field
            sys.exit(f"{prog}: error: {unknown_field_message(e)}")
        except (flags.Error, ValueError, TypeError, OSError) as e:
            sys.exit(f"{prog}: error: {error_text(e)}")

    return parse


def run_app(main: Callable[[list[str]], None], prog: str,
            flags_parser: Callable[[list[str]], list[str]] | None = None) -> None:
    """absl's app.run with one-line flag errors. A reader of stdout that stops early (`| head`)
    ends the program with status 1, Ctrl-C with 130 and one line, and a file it cannot read or
    write (a missing folder, a full disk) with 1 and one line naming it, none with a traceback;
    what the program writes is atomic, so all leave only whole files behind."""

    def quietly(argv: list[str]) -> None:
        if signal.getsignal(signal.SIGINT) is stopped_while_starting:
            signal.signal(signal.SIGINT, signal.default_int_handler)  # the line below from now on
        try:
            main(argv)
            sys.stdout.flush()
        except BrokenPipeError:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the exit flush too
            sys.exit(1)
        except OSError as e:
            problem = f"{e.filename}: {e.strerror}" if e.filename and e.strerror else str(e)
            sys.exit(f"{prog}: error: {problem}")
        except GLConfigError as e:  # a bad MUJOCO_GL, found when a tool first builds a task
            sys.exit(f"{prog}: error: {e}")
        except KeyboardInterrupt:
            print(f"{prog}: stopped by SIGINT (Ctrl-C); what it wrote is whole; the same "
                  "command goes on from there", file=sys.stderr)
            sys.exit(128 + signal.SIGINT)

    app.run(quietly, flags_parser=flags_parser or one_line_flags_parser(prog))


MAX_SEEDS = 1000


def parse_seeds(text: str) -> list[int]:
    """'0-2,7' -> [0, 1, 2, 7]."""
    from gac_dmc.config import ConfigError  # here: every program imports cli before its flags

    try:
        spans = [range(int(low), int(high or low) + 1)
                 for low, _, high in (part.partition("-") for part in text.split(","))]
    except ValueError:
        raise ConfigError(f"--seeds={text!r} is not a list of seeds like 0-4 or 0,2,7") from None
    if sum(map(len, spans)) > MAX_SEEDS:  # a slip such as 0-100000000 for 0-10
        raise ConfigError(f"--seeds={text!r} names more than {MAX_SEEDS} seeds")
    seeds = [seed for span in spans for seed in span]
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds={text!r} must name distinct non-negative seeds")
    return seeds


def run_reader_main(prog: str, work: Callable[[], list[str]]) -> Callable[[list[str]], None]:
    """main() of a tool that reads a run folder: `work` validates its flags and returns the lines
    to print; a bad flag value, a missing file or an unreadable checkpoint ends in one line."""

    def main(argv: list[str]) -> None:
        if len(argv) > 1:
            sys.exit(f"{prog}: error: unexpected arguments {argv[1:]}; use --flag=value")
        logging.set_verbosity(logging.WARNING)
        from gac_dmc.checkpointing import CheckpointError

        try:
            lines = work()
        except (ValueError, OSError, CheckpointError) as e:
            sys.exit(f"{prog}: error: {e}")
        print("\n".join(lines))

    return main
