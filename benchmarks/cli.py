"""Start-up of the light client: `client domains --json` and `client --help`, against the
same with Gymnasium imported first, measured in the same run.

    .venv/bin/python benchmarks/cli.py [--runs 10] [--output benchmarks/results/cli.json]

Issue 15 asks that `client domains` start in under 1 s. shared.domains now imports
Gymnasium on the first make_env, not when it is imported (the catalogue is plain data),
so `client domains` and `client --help` load neither Gymnasium nor MuJoCo. The
comparison rows force that import back in front of the same CLI
(`python -c "import gymnasium; from client.cli import app; app()" domains --json`):
the cost the lazy import removed. A `python -c pass` row is the interpreter's own floor.

Each run is a fresh process (os.posix_spawn, stdout and stderr to /dev/null), waited for
with os.wait4, which gives that child's own peak RSS and CPU time (what
resource.getrusage(RUSAGE_CHILDREN) reports, per child instead of the running maximum).
Wall time is spawn to exit. The cases take turns (one run of each, then the next round),
after one unmeasured warm-up run each, so that load drift on a shared machine hits every
case alike; the load average before and after is recorded, since on a busy machine every
wall time is longer than on an idle one (the CPU times much less so).

Prints a table and writes JSON (default benchmarks/results/cli.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
RESULTS = REPO_ROOT / "benchmarks" / "results" / "cli.json"
TARGET_S = 1.0
CLI = "from client.cli import app; app()"
CLI_GYMNASIUM_FIRST = "import gymnasium; from client.cli import app; app()"


@dataclass(frozen=True)
class Case:
    name: str
    argv: list[str]
    command: str  # the CLI command it runs ("" for the floor)
    group: str  # "now", "gymnasium first", "floor"


def console_script() -> str | None:
    """The `client` entry point of this interpreter's environment, if installed."""
    path = Path(sys.executable).parent / "client"
    return str(path) if path.is_file() and os.access(path, os.X_OK) else None


def cases() -> list[Case]:
    python = sys.executable
    rows = [Case("python -c pass", [python, "-c", "pass"], "", "floor")]
    script = console_script()
    for command in (["domains", "--json"], ["--help"]):
        text = " ".join(command)
        if script is not None:
            rows.append(Case(f"client {text}", [script, *command], text, "now"))
        rows.append(Case(f"python -c '{CLI}' {text}", [python, "-c", CLI, *command], text, "now"))
        rows.append(
            Case(
                f"python -c '{CLI_GYMNASIUM_FIRST}' {text}",
                [python, "-c", CLI_GYMNASIUM_FIRST, *command],
                text,
                "gymnasium first",
            )
        )
    return rows


def environment() -> dict[str, str]:
    """This checkout first on the path (an editable install elsewhere comes after it)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH")) if p)
    env.pop("PANDR_DEBUG", None)
    return env


def check(case: Case, env: dict[str, str]) -> None:
    """The case does what it says: exit 0, and `domains --json` prints the catalogue."""
    done = subprocess.run(case.argv, capture_output=True, text=True, env=env, timeout=120)
    if done.returncode != 0:
        raise SystemExit(f"{case.name}: exit {done.returncode}: {done.stderr.strip()}")
    if case.command == "domains --json":
        names = [row["name"] for row in json.loads(done.stdout)]
        if "spaceship-charge" not in names:
            raise SystemExit(f"{case.name}: no spaceship-charge in {names}")


def run_once(case: Case, env: dict[str, str]) -> dict[str, float]:
    actions = [(os.POSIX_SPAWN_OPEN, fd, os.devnull, os.O_WRONLY, 0) for fd in (1, 2)]
    started = time.perf_counter()
    pid = os.posix_spawn(case.argv[0], case.argv, env, file_actions=actions)
    _, status, usage = os.wait4(pid, 0)
    wall = time.perf_counter() - started
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{case.name}: exit {os.waitstatus_to_exitcode(status)}")
    return {
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_mb": usage.ru_maxrss / 1024,
    }  # ru_maxrss: KiB on Linux


def percentile(values: list[float], q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default)."""
    ordered = sorted(values)
    position = (len(ordered) - 1) * q
    low = int(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def summary(values: list[float]) -> dict[str, float]:
    return {
        "median": statistics.median(values),
        "p90": percentile(values, 0.9),
        "min": min(values),
        "max": max(values),
    }


def measure(selected: list[Case], runs: int, env: dict[str, str]) -> list[dict[str, Any]]:
    for case in selected:
        check(case, env)
        run_once(case, env)  # warm-up: the page cache, .pyc files
    samples: dict[str, list[dict[str, float]]] = {case.name: [] for case in selected}
    for _ in range(runs):
        for case in selected:
            samples[case.name].append(run_once(case, env))
    rows = []
    for case in selected:
        got = samples[case.name]
        rows.append(
            {
                "case": case.name,
                "group": case.group,
                "command": case.command,
                "argv": shlex.join(case.argv),
                "runs": runs,
                "wall_s": summary([s["wall_s"] for s in got]),
                "cpu_s": summary([s["cpu_s"] for s in got]),
                "peak_rss_mb": summary([s["peak_rss_mb"] for s in got]),
                "wall_samples_s": [round(s["wall_s"], 4) for s in got],
            }
        )
    return rows


def verdict(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """`client domains --json` now (the console script where installed) against the target,
    and what importing Gymnasium first adds to it (median wall and CPU time)."""
    now = [r for r in rows if r["command"] == "domains --json" and r["group"] == "now"][0]
    first = [
        r for r in rows if r["command"] == "domains --json" and r["group"] == "gymnasium first"
    ][0]
    return {
        "case": now["case"],
        "median_wall_s": now["wall_s"]["median"],
        "target_s": TARGET_S,
        "met": now["wall_s"]["median"] < TARGET_S,
        "gymnasium_first_adds_wall_s": first["wall_s"]["median"] - now["wall_s"]["median"],
        "gymnasium_first_adds_cpu_s": first["cpu_s"]["median"] - now["cpu_s"]["median"],
        "gymnasium_first_adds_rss_mb": (
            first["peak_rss_mb"]["median"] - now["peak_rss_mb"]["median"]
        ),
    }


def print_table(rows: list[dict[str, Any]], load: tuple[list[float], list[float]]) -> None:
    print(
        f"load average before {', '.join(f'{x:.2f}' for x in load[0])}, "
        f"after {', '.join(f'{x:.2f}' for x in load[1])}"
    )
    width = max(len(row["case"]) for row in rows)
    header = (
        f"{'case':<{width}} {'wall p50 s':>10} {'p90 s':>6} {'CPU p50 s':>9} {'RSS p50 MB':>10}"
    )
    print(header)
    print("-" * len(header))
    for row in rows:
        print(
            f"{row['case']:<{width}} {row['wall_s']['median']:>10.3f} "
            f"{row['wall_s']['p90']:>6.3f} {row['cpu_s']['median']:>9.3f} "
            f"{row['peak_rss_mb']['median']:>10.1f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10, help="measured runs per case")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    env = environment()
    selected = cases()
    load_before = list(os.getloadavg())
    rows = measure(selected, args.runs, env)
    load_after = list(os.getloadavg())
    print_table(rows, (load_before, load_after))
    result = verdict(rows)
    print(
        f"client domains --json: median {result['median_wall_s']:.3f} s (target < "
        f"{TARGET_S} s: {'met' if result['met'] else 'not met'}); Gymnasium first adds "
        f"{result['gymnasium_first_adds_wall_s']:.3f} s wall, "
        f"{result['gymnasium_first_adds_cpu_s']:.3f} s CPU, "
        f"{result['gymnasium_first_adds_rss_mb']:.1f} MB"
    )
    report = {
        "measured": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": shlex.join([Path(sys.executable).name, "benchmarks/cli.py", *sys.argv[1:]]),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "git_commit": git_commit(),
        "niceness": os.nice(0),
        "runs": args.runs,
        "load_average_before": load_before,
        "load_average_after": load_after,
        "rows": rows,
        "verdict": result,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tmp_output = args.output.with_suffix(".json.tmp")
    tmp_output.write_text(json.dumps(report, indent=2) + "\n")
    tmp_output.replace(args.output)


def git_commit() -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except OSError:
        return None
    return done.stdout.strip() or None


if __name__ == "__main__":
    main()
