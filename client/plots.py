"""Figures the client draws from the server's resources: a job's training curves.

matplotlib is the `[plots]` extra: `require_matplotlib()` says so in one line (exit 6)
before any request is sent, and nothing here imports it at module level, so that
`client jobs` without --plot stays light (tests/client/test_cli_imports.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from client.errors import MissingExtra

STAGE_ORDER = ("joint_pretraining", "representation", "value")


def require_matplotlib(command: str) -> None:
    """MissingExtra (exit 6, one line) where matplotlib cannot be imported."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise MissingExtra("plots", command, "matplotlib") from None


def stages(history: dict[str, list[dict[str, Any]]]) -> list[str]:
    """The stages with points, in training order (unknown stages after, by name)."""
    known = [s for s in STAGE_ORDER if history.get(s)]
    return known + sorted(s for s in history if s not in STAGE_ORDER and history[s])


def plot_job_history(job: dict[str, Any], path: Path) -> list[str]:
    """Write a PNG of `job`'s loss history (GET /jobs/{id}'s `history`): one panel per
    stage, one line per loss against the step. Returns the stages drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    history = job.get("history") or {}
    drawn = stages(history)
    if not drawn:
        raise ValueError(f"job {job['id']} has no loss history yet (state {job['state']})")
    figure, axes = plt.subplots(1, len(drawn), figsize=(4.2 * len(drawn), 3.4), squeeze=False)
    for axis, stage in zip(axes[0], drawn, strict=True):
        points = history[stage]
        steps = [point["step"] for point in points]
        names = sorted({name for point in points for name in point["losses"]})
        for name in names:
            axis.plot(
                steps,
                [point["losses"].get(name, float("nan")) for point in points],
                label=name,
                linewidth=1.2,
            )
        axis.set_title(stage)
        axis.set_xlabel("step")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    axes[0][0].set_ylabel("loss")
    figure.suptitle(
        f"job {job['id']}: {job['algorithm']} on {job['dataset']} "
        f"({job['preset']} preset, seed {job['seed']}, {job['state']})",
        fontsize=10,
    )
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png", dpi=110)
    plt.close(figure)
    return drawn
