"""The client's exceptions and the CLI's exit codes: expected failures end in one line.

Light on purpose (standard library only): every command imports it, `client domains` too.
"""

from __future__ import annotations

import functools
import os
import sys
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_UNREACHABLE = 3
EXIT_REJECTED = 4
EXIT_SERVER_ERROR = 5
EXIT_MISSING_EXTRA = 6
EXIT_INTERRUPTED = 130

EXIT_CODES: dict[int, str] = {
    EXIT_OK: "done",
    EXIT_FAILED: "the work ran and failed (a job failed or was cancelled, a collection failed)",
    EXIT_USAGE: "usage: a bad option, file or JSON, or an unknown name (nothing was sent)",
    EXIT_UNREACHABLE: "the server could not be reached (refused, timed out, bad URL)",
    EXIT_REJECTED: "refused input: the server's 4xx (unknown dataset, invalid field, token) "
    "or a name that does not exist there",
    EXIT_SERVER_ERROR: "the server failed (5xx, after the retries)",
    EXIT_MISSING_EXTRA: "the command needs an optional extra that is not installed",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C)",
}


class ApiError(Exception):
    """The server answered 4xx or 5xx; `detail` is its message (it names the field)."""

    def __init__(
        self,
        status: int,
        detail: str,
        method: str = "",
        url: str = "",
        retry_after: float | bool = True,
    ) -> None:
        where = " ".join(part for part in (method, url) if part)
        super().__init__(f"{status} {where}: {detail}" if where else f"{status}: {detail}")
        self.status = status
        self.detail = detail
        self.method = method
        self.url = url
        self.retry_after = retry_after  # seconds from Retry-After; True: none was given


class ServerUnreachable(ConnectionError):
    """No answer from the server at `url` (connection refused, timeout, DNS), after retries."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"cannot reach the server at {url}: {reason}")
        self.url = url
        self.reason = reason


class UsageError(Exception):
    """Input the client refuses before it sends anything; the message names the option."""


class Rejected(Exception):
    """Input refused once looked up (EXIT_REJECTED): no such model, the wrong domain."""


class MissingExtra(ImportError):
    """A command needs an optional dependency group (`pip install 'pandr[NAME]'`)."""

    def __init__(self, extra: str, command: str, module: str) -> None:
        super().__init__(
            f"{command} needs the [{extra}] extra ({module} is not installed): "
            f"pip install 'pandr[{extra}]'"
        )
        self.extra = extra


class Failed(Exception):
    """The work ran and did not succeed (EXIT_FAILED), e.g. a training job failed."""


def exit_code_help() -> str:
    """The exit codes, for `client --help`."""
    lines = [f"{code}  {meaning}" for code, meaning in EXIT_CODES.items()]
    return "Exit codes:\n\n" + "\n\n".join(lines)


_debug = False


def set_debug(on: bool) -> None:
    """`client --debug`: tracebacks for expected failures too."""
    global _debug
    _debug = on


def debug_enabled() -> bool:
    return _debug or os.environ.get("PANDR_DEBUG", "").lower() not in ("", "0", "false", "no")


def classify(error: BaseException) -> tuple[int, str] | None:
    """(exit code, one line) for an expected failure, None for a bug."""
    if isinstance(error, MissingExtra):
        return EXIT_MISSING_EXTRA, str(error)
    if isinstance(error, ServerUnreachable):
        return EXIT_UNREACHABLE, str(error)
    if isinstance(error, ApiError):
        request = f"{error.method} {error.url}".strip()
        if error.status >= 500:
            return EXIT_SERVER_ERROR, f"server error {error.status} on {request}: {error.detail}"
        return EXIT_REJECTED, f"refused ({error.status} on {request}): {error.detail}"
    if isinstance(error, Rejected):
        return EXIT_REJECTED, str(error)
    if isinstance(error, UsageError):
        return EXIT_USAGE, str(error)
    if isinstance(error, Failed):
        return EXIT_FAILED, str(error)
    return None


F = TypeVar("F", bound=Callable[..., Any])


def cli_errors(name: str) -> Callable[[F], F]:
    """Run a command so that an expected failure prints `client NAME: <line>` to stderr and
    exits with its code; with --debug or PANDR_DEBUG=1 the traceback is printed first."""

    def wrap(command: F) -> F:
        @functools.wraps(command)
        def run(*args: Any, **kwargs: Any) -> Any:
            try:
                return command(*args, **kwargs)
            except Exception as error:
                known = classify(error)
                if known is None:
                    raise
                if debug_enabled():
                    traceback.print_exc()
                code, line = known
                print(f"client {name}: {line}", file=sys.stderr)
                raise SystemExit(code) from None

        return run  # type: ignore[return-value]

    return wrap
