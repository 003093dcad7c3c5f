"""Cases that each need an interpreter of their own (what they import, how they exit), for
the cost of one: `run_forked(prelude, cases)` starts one interpreter, which runs `prelude`
once, then forks a child per case. The child runs the case's code as `python -c CODE`
would (its exit code: SystemExit's, or 1 with the traceback on stderr), with the case's
environment variables added, its stdout and stderr captured. So a case starts from a fresh
interpreter's modules plus the prelude's: an import check stays exact for any module the
prelude does not import (a prelude may assert so itself).
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Mapping

RUNNER = """
import json, os, sys, tempfile, traceback

prelude, cases = json.loads(sys.argv[1])
exec(compile(prelude, "<prelude>", "exec"), {"__name__": "__prelude__"})


def run(code):
    try:
        exec(compile(code, "<string>", "exec"), {"__name__": "__main__"})
    except SystemExit as stop:
        if stop.code is None or isinstance(stop.code, int):
            return stop.code or 0
        print(stop.code, file=sys.stderr)
        return 1
    except BaseException:
        traceback.print_exc()
        return 1
    return 0


answers = {}
for name, (code, env) in cases.items():
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            status = 1
            try:
                os.dup2(out.fileno(), 1)
                os.dup2(err.fileno(), 2)
                os.environ.update(env)
                status = run(code)
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(status)
        _, status = os.waitpid(pid, 0)
        out.seek(0)
        err.seek(0)
        code = os.waitstatus_to_exitcode(status)
        answers[name] = [code, out.read().decode(), err.read().decode()]
print(json.dumps(answers))
"""


def run_forked(
    prelude: str,
    cases: Mapping[str, tuple[str, Mapping[str, str]]],
    timeout_s: float = 300,
) -> dict[str, subprocess.CompletedProcess[str]]:
    """name -> (code, environment) in; name -> the child's exit code, stdout and stderr."""
    done = subprocess.run(
        [sys.executable, "-c", RUNNER, json.dumps([prelude, cases])],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    assert done.returncode == 0, done.stderr
    answers = json.loads(done.stdout.strip().splitlines()[-1])
    assert answers.keys() == cases.keys(), answers
    return {
        name: subprocess.CompletedProcess(cases[name][0], *answer)
        for name, answer in answers.items()
    }
