"""The command-line conventions every console entry point of the stack shares (docs/cli.md).

Plain argparse and the standard library only (no rclpy), so every layer can use it:

* ``Exit``: the one exit-code table of every tool and node; a number means one cause.
* ``conventions(parser)``: ``--version`` and a help formatter that shows every default, on a
  parser and all its sub-commands.
* ``add_renamed``: a flag under its new name with the old spelling still accepted for one
  release, with a deprecation line on stderr.
* ``optional_values``: flags with an optional value (``--view [web|native]``) take the next
  word only when it is one of their values, so ``--view paper`` leaves ``paper`` as the
  scenario.
* ``comma_list``: list flags take comma-separated values.
* ``node_cli``: ``--help`` and ``--version`` of a ROS node entry point, answered before any
  rclpy call, with the node's ROS name and its parameters (``--ros-args`` untouched).
"""

from __future__ import annotations

import argparse
import enum
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, TextIO

PACKAGE = "attitude_stack"


class Exit(enum.IntEnum):
    """Exit codes of every tool and node of the stack: one cause per number."""

    OK = 0                  #: done as asked
    FAILED = 1              #: a failure not listed below (a node failed, unreadable input)
    USAGE = 2               #: bad command line, parameter, scenario or key file (argparse too)
    LOCKSTEP_TIMEOUT = 3    #: lockstep: a sample was not answered within lockstep_timeout_s
    START_TIMEOUT = 4       #: the start (signal, trigger, announced run) never came in time
    RECORDER_TIMEOUT = 5    #: lockstep: the recorder's watermark did not advance in time
    LAUNCHER_GONE = 6       #: a remote node: the run's launcher left the graph mid-run
    DEVICE_MODE = 7         #: HIL: the device's HELLO contradicts time_mode or rate_hz
    LINK_FAILED = 8         #: HIL: the link (UDP socket, pty, serial port) cannot be opened
    MISMATCH = 9            #: resim --check, campaign rerun: the result differs from the log
    TRIALS_FAILED = 10      #: a campaign finished, but some trials failed
    PORT_IN_USE = 11        #: a server port (live view, Foxglove) cannot be bound
    DOMAIN_IN_USE = 12      #: the run's DDS domain: another run here, or another stack's nodes
    RESTARTS_SPENT = 13     #: a node failed once more than its supervision's restart budget
    INTERRUPTED = 130       #: stopped by Ctrl-C (SIGINT) or SIGTERM before it was done


#: what each code means, as docs/cli.md's exit-code table says it (checked by a test)
EXIT_MEANING: dict[Exit, str] = {
    Exit.OK: "done as asked",
    Exit.FAILED: "a failure not listed below: a node failed, an input cannot be read",
    Exit.USAGE: "bad command line, parameter, scenario, campaign or key file",
    Exit.LOCKSTEP_TIMEOUT: "lockstep: a sample was not answered within lockstep_timeout_s",
    Exit.START_TIMEOUT: "the start signal, trigger or announced run never came in time",
    Exit.RECORDER_TIMEOUT: "lockstep: the recorder's watermark did not advance in time",
    Exit.LAUNCHER_GONE: "a remote node: the run's launcher left the graph mid-run",
    Exit.DEVICE_MODE: "HIL: the device's HELLO contradicts time_mode or rate_hz",
    Exit.LINK_FAILED: "HIL: the link (UDP socket, pty, serial port) cannot be opened",
    Exit.MISMATCH: "resim --check, campaign rerun: the result differs from the recorded one",
    Exit.TRIALS_FAILED: "a campaign finished, but some trials failed",
    Exit.PORT_IN_USE: "a server port (live view, Foxglove) cannot be bound",
    Exit.DOMAIN_IN_USE: "the run's DDS domain is flown by another run on this host, or the "
                        "graph shows another stack's nodes on it",
    Exit.RESTARTS_SPENT: "a node failed once more than its supervision policy's restart "
                         "budget allows (max_restarts within within_s)",
    Exit.INTERRUPTED: "stopped by Ctrl-C (SIGINT) or SIGTERM before it was done",
}


#: the causes a supervisor (the launcher) passes on when a node exits with their code
NODE_CAUSES = frozenset({Exit.USAGE, Exit.LOCKSTEP_TIMEOUT, Exit.START_TIMEOUT,
                         Exit.RECORDER_TIMEOUT, Exit.DEVICE_MODE, Exit.LINK_FAILED})


def as_flags(message: object, flags: Mapping[str, str]) -> str:
    """A library error's text as its command line says it: each parameter name the library
    names (``start_offset_s: ...``, at the start or after a space or a parenthesis, followed
    by a colon or a space and a word: ``engine stack: ...``) replaced by the flag that sets it
    (``--start-offset-s: ...``). Library functions name their values; each CLI maps them to
    its flags with this.

    Parameters
    ----------
    message : object
        The error (its ``str``).
    flags : mapping
        Parameter name -> flag.

    Returns
    -------
    str
    """
    import re

    text = str(message)
    if not flags:
        return text
    names = "|".join(re.escape(n) for n in sorted(flags, key=len, reverse=True))
    pattern = re.compile(rf"(^|[ (])({names})(?=:| \w+:)")
    return pattern.sub(lambda m: m.group(1) + flags[m.group(2)], text)


def node_failure_code(returncode: int | None) -> int:
    """The supervisor's exit code for a node that exited with ``returncode``: the node's own
    when the table names its cause, else Exit.FAILED (a crash, a signal, an unlisted code)."""
    return int(returncode) if returncode in NODE_CAUSES else int(Exit.FAILED)


def version() -> str:
    """The installed package's version (``setup.py``), or ``unknown`` outside an install."""
    from importlib import metadata

    try:
        return metadata.version(PACKAGE)
    except metadata.PackageNotFoundError:
        return "unknown"


def version_line(prog: str) -> str:
    return f"{prog} ({PACKAGE}) {version()}"


class HelpFormatter(argparse.HelpFormatter):
    """Adds ``(default: X)`` to every option whose help does not say its default already;
    flags (``store_true``) and options without a default (None) are left as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "default" in text or default is None or default is False or \
                default == argparse.SUPPRESS or \
                action.nargs == 0 or isinstance(action, argparse._VersionAction):
            return text
        if isinstance(default, list | tuple):
            shown = ",".join(str(x) for x in default)
        else:
            shown = str(default)
        return f"{text} (default: {shown.replace('%', '%%')})"


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """name -> parser of each sub-command of ``parser`` (none: empty)."""
    out: dict[str, argparse.ArgumentParser] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            out.update(action.choices)
    return out


def exit_codes_epilog() -> str:
    """One line of every exit code, for the end of each tool's --help."""
    return ("exit codes: " + "; ".join(f"{int(e)} {e.name.lower().replace('_', ' ')}"
                                       for e in Exit) + " (docs/cli.md)")


def conventions(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--version``, the defaults-showing help and the exit codes at its end, on ``parser``
    and its sub-commands."""
    parser.formatter_class = HelpFormatter
    if parser.epilog is None:
        parser.epilog = exit_codes_epilog()
    if not any("--version" in a.option_strings for a in parser._actions):
        parser.add_argument("--version", action="version", version=version_line(parser.prog),
                            help="print the version and exit")
    for sub in subcommands(parser).values():
        conventions(sub)
    return parser


class _Renamed(argparse.Action):
    """The old spelling of a renamed flag: stores like the new one, and says so on stderr."""

    def __init__(self, option_strings: Sequence[str], dest: str, new: str = "",
                 inner: type[argparse.Action] | None = None, **kwargs: Any) -> None:
        self.new = new
        self.inner = inner
        self._kwargs = dict(kwargs)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        print(f"{parser.prog}: {option_string} is deprecated and goes in the next release; "
              f"use {self.new}", file=sys.stderr, flush=True)
        if self.inner is not None:
            self.inner(self.option_strings, self.dest, **self._kwargs)(
                parser, namespace, values, option_string)
        else:
            setattr(namespace, self.dest, values)


#: (parser prog, old flag) -> new flag of every rename made with ``add_renamed``
RENAMED: dict[tuple[str, str], str] = {}


def add_renamed(parser: argparse.ArgumentParser, new: str, old: str,
                **kwargs: Any) -> argparse.Action:
    """Add ``new`` as ``parser.add_argument(new, **kwargs)`` and ``old`` (hidden from the
    help) as a deprecated spelling that stores into the same destination."""
    action = parser.add_argument(new, **kwargs)
    extra: dict[str, Any] = dict(type=action.type, choices=action.choices, nargs=action.nargs,
                                 const=action.const, metavar=action.metavar)
    if isinstance(kwargs.get("action"), type):
        extra["inner"] = kwargs["action"]
    parser.add_argument(old, dest=action.dest, action=_Renamed, new=new,
                        default=argparse.SUPPRESS, help=argparse.SUPPRESS, **extra)
    RENAMED[(parser.prog, old)] = new
    return action


def optional_values(argv: Sequence[str],
                    flags: dict[str, tuple[Callable[[str], bool], str]]) -> list[str]:
    """``argv`` with each ``FLAG WORD`` whose WORD is not a value of FLAG (``flags``: FLAG ->
    (is its value, the value when none is given)) rewritten ``FLAG=VALUE WORD``, so that an
    optional-value flag never swallows the positional after it."""
    out: list[str] = []
    words = list(argv)
    i = 0
    while i < len(words):
        word = words[i]
        if word == "--":
            out += words[i:]
            break
        if word in flags:
            is_value, const = flags[word]
            following = words[i + 1] if i + 1 < len(words) else None
            if following is None or following.startswith("-") or not is_value(following):
                out.append(f"{word}={const}")
                i += 1
                continue
        out.append(word)
        i += 1
    return out


class CommaList(argparse.Action):
    """A list flag: one or more words, each of comma-separated items, flattened."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        words = [values] if isinstance(values, str) else list(values)
        setattr(namespace, self.dest, [x for w in words for x in w.split(",") if x])


def comma_list(parser: argparse.ArgumentParser, *names: str, **kwargs: Any) -> argparse.Action:
    """``parser.add_argument(*names, nargs="+", action=CommaList, ...)``."""
    kwargs.setdefault("nargs", "+")
    return parser.add_argument(*names, action=CommaList, **kwargs)


# -- the ROS node entry points ----------------------------------------------------------------
def node_help(prog: str, node_name: str, summary: str, specs: Iterable[Any]) -> str:
    """The ``--help`` text of a ROS node entry point: usage, its ROS node name (the key of a
    ``--params-file``) and every declared parameter with default, unit and meaning."""
    lines = [f"usage: {prog} [-h] [--version] [--ros-args [-p NAME:=VALUE ...] "
             f"[--params-file FILE] [-r FROM:=TO ...]]", "",
             summary.strip().split("\n\n")[0], "",
             f"ROS node name: {node_name} (a --params-file sets its parameters under "
             f"'{node_name}:' then 'ros__parameters:'; a file keyed otherwise applies nothing)",
             "", "parameters (-p NAME:=VALUE; default [unit]):"]
    for s in specs:
        unit = f" [{s.unit}]" if s.unit else ""
        lines.append(f"  {s.name} = {s.default!r}{unit}")
        lines.append(f"      {s.description}")
    lines += ["", exit_codes_epilog(), "Every parameter of every node: docs/parameters.md."]
    return "\n".join(lines) + "\n"


def node_cli(prog: str, node_name: str, summary: str, specs: Iterable[Any],
             argv: Sequence[str] | None = None, out: TextIO | None = None) -> int | None:
    """Answer ``-h``/``--help``/``--version`` given before ``--ros-args`` (or with no
    ``--ros-args``): print and return Exit.OK. None: start the node as usual."""
    words = list(sys.argv if argv is None else argv)[1:]
    own = words[:words.index("--ros-args")] if "--ros-args" in words else words
    out = out or sys.stdout
    if "-h" in own or "--help" in own:
        out.write(node_help(prog, node_name, summary, specs))
        return int(Exit.OK)
    if "--version" in own:
        out.write(version_line(prog) + "\n")
        return int(Exit.OK)
    return None
