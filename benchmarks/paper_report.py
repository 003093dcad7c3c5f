"""docs/results.md and its plots, generated from benchmarks/results/<domain>.json.

The anchors are facts from the papers, kept here as data with their source; every other
number in the doc is read from the JSON files that `benchmarks/paper.py` wrote.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shared.domains import DOMAINS

DOMAIN_ORDER = ("spaceship-charge", "swimmer-fluid", "ant-wind", "halfcheetah-mass")

# Reported adaptation returns on the five test variants, read off the papers' bar charts
# (estimates). Source: ../shared/reference/algorithm-notes.md, "Reported adaptation
# returns on the five test variants (anchors)": PAnDR paper (Sang et al., IJCAI 2022)
# Fig. 3; PDVF paper (Raileanu et al., 2020).
ANCHOR_COLUMNS = ("PAnDR (PAnDR paper)", "PDVF (PAnDR paper)", "PDVF (PDVF paper)",
                  "PPO trained on the test variant")
ANCHORS: dict[str, tuple[str, str, str, str]] = {
    "spaceship-charge": ("0.77-0.82", "0.16-0.34", "0.98, 0.99, 0.96, 0.92, 0.91", "0.86-0.98"),
    "ant-wind": ("405, 510, 625, 740, 775", "310-640", "290, 365, 422, 490, 543", "460-697"),
    "swimmer-fluid": ("88-164", "40-131", "102, 132, 160, 183, 197", "97-198"),
    "halfcheetah-mass": ("520, 580, 850, 800, 790", "65-95", "-", "360-900"),
}

# The PAnDR paper's appendix (../shared/reference/pandr-paper.tex), PAnDR's return per
# test environment (rows 1-5): "Policy performance against GA steps" (columns 10, 20, 50,
# 100, 200 steps) and "Policy evaluation at different GA frequency" (K = 1, 2, 5, 10, 20,
# last, over 200 steps). Means only (the tables also give +- std).
PAPER_GA_STEPS = (10, 20, 50, 100, 200)
PAPER_EVERY = ("1", "2", "5", "10", "20", "last")
PAPER_GA_TABLE: dict[str, list[list[float]]] = {
    "ant-wind": [[371.0, 388.1, 404.9, 416.5, 428.3], [472.3, 494.9, 513.5, 528.2, 540.6],
                 [555.5, 589.4, 612.7, 622.3, 648.0], [639.1, 665.3, 694.8, 715.3, 730.7],
                 [668.9, 694.5, 727.2, 752.1, 797.2]],
    "spaceship-charge": [[0.556, 0.630, 0.661, 0.698, 0.793], [0.718, 0.762, 0.819, 0.848, 0.858],
                         [0.797, 0.829, 0.861, 0.868, 0.872], [0.753, 0.801, 0.837, 0.853, 0.869],
                         [0.681, 0.732, 0.755, 0.794, 0.808]],
    "swimmer-fluid": [[52.2, 54.0, 62.6, 71.7, 80.0], [83.1, 85.1, 93.1, 103.4, 105.7],
                      [109.4, 112.6, 121.2, 127.8, 132.8], [132.3, 135.0, 141.9, 149.1, 154.3],
                      [144.4, 146.8, 154.1, 161.5, 167.4]],
    "halfcheetah-mass": [[385.3, 423.3, 478.2, 508.7, 529.4], [503.0, 503.8, 632.9, 638.6, 656.8],
                         [404.4, 591.9, 694.5, 813.9, 816.19], [536.4, 631.0, 711.4, 724.5, 807.3],
                         [461.3, 577.5, 657.7, 731.4, 803.9]],
}
PAPER_EVERY_TABLE: dict[str, list[list[float]]] = {
    "ant-wind": [[428.3, 407.4, 386.4, 369.5, 351.4, 265.8],
                 [540.6, 519.1, 485.0, 466.2, 452.7, 335.7],
                 [648.0, 626.0, 604.5, 587.7, 565.5, 402.6],
                 [730.7, 707.7, 679.2, 663.8, 649.1, 463.6],
                 [797.2, 773.3, 739.7, 716.9, 680.1, 504.8]],
    "spaceship-charge": [[0.793, 0.724, 0.630, 0.567, 0.520, 0.203],
                         [0.858, 0.833, 0.729, 0.684, 0.664, 0.187],
                         [0.872, 0.858, 0.827, 0.800, 0.770, 0.17],
                         [0.869, 0.836, 0.822, 0.809, 0.770, 0.211],
                         [0.808, 0.789, 0.767, 0.745, 0.707, 0.21]],
    "swimmer-fluid": [[80.0, 73.9, 54.5, 52.8, 51.0, 42.0],
                      [105.7, 104.7, 86.0, 85.2, 83.0, 74.0],
                      [132.8, 129.9, 110.7, 109.1, 108.0, 98.9],
                      [154.3, 151.4, 136.2, 135.1, 133.4, 123.4],
                      [167.4, 164.0, 149.6, 148.1, 145.8, 134.8]],
    "halfcheetah-mass": [[529.4, 524.5, 521.7, 494.4, 486.9, 314.0],
                         [656.8, 642.1, 636.7, 613.8, 591.4, 312.2],
                         [816.19, 781.5, 681.6, 645.7, 578.8, 272.2],
                         [807.3, 742.5, 577.4, 519.6, 410.2, 93.6],
                         [803.9, 754.5, 463.6, 392.6, 280.9, -91.2]],
}

BASELINE_ROWS = (("oracle", "oracle (PPO trained on the test variant)"),
                 ("train_mean", "train collectors, mean (blind pick)"),
                 ("train_best", "train collectors, best per variant (perfect pick)"),
                 ("probe", "probe collector, no adaptation"),
                 ("random", "random policy"))


def fmt(value: float | None, scale: float | None = None) -> str:
    """Numbers at a precision that suits the domain's return scale."""
    if value is None or not math.isfinite(value):
        return "n/a"
    reference = abs(scale) if scale is not None else abs(value)
    if 0 < reference < 0.01:
        return f"{value:.3g}"
    if reference >= 100:
        return f"{value:.0f}"
    if reference >= 10:
        return f"{value:.1f}"
    return f"{value:.3f}"


def pm(entry: Mapping[str, Any] | None, scale: float) -> str:
    if entry is None:
        return "n/a"
    return f"{fmt(entry['mean'], scale)} +- {fmt(entry['std'], scale)}"


def load_results(results_dir: Path) -> dict[str, dict[str, Any]]:
    found = {}
    for domain in DOMAIN_ORDER:
        path = results_dir / f"{domain}.json"
        if path.is_file():
            found[domain] = json.loads(path.read_text())
    return found


def baseline_value(results: Mapping[str, Any], name: str) -> float:
    base = results["baselines"]
    return {"oracle": base["oracle"]["mean"], "train_mean": base["train_collectors"]["mean"],
            "train_best": base["train_collectors"]["best"], "probe": base["probe"]["mean"],
            "random": base["random"]["mean"]}[name]


def baseline_per_variant(results: Mapping[str, Any], name: str, variant: str) -> float:
    base = results["baselines"]
    table = {"oracle": lambda: base["oracle"]["per_variant"][variant]["mean"],
             "train_mean": lambda: base["train_collectors"]["per_variant"][variant]["mean"],
             "train_best": lambda: base["train_collectors"]["per_variant"][variant]["best"],
             "probe": lambda: base["probe"]["per_variant"][variant]["mean"],
             "random": lambda: base["random"]["per_variant"][variant]["mean"]}
    return table[name]()


# Markdown


def header_lines() -> list[str]:
    return [
        "# Results: the paper's comparison on our stack",
        "",
        "Generated by `benchmarks/paper.py` from `benchmarks/results/<domain>.json`; do not "
        "edit by hand (`.venv/bin/python benchmarks/paper.py --report-only` rewrites it). "
        "Every number below except the anchors comes from those files, and they from runs.",
        "",
        "## Running it",
        "",
        "```bash",
        "# one domain, from one bench dataset (collects it first if the server lacks it):",
        ".venv/bin/python benchmarks/paper.py --domain spaceship-charge",
        "# in the background, with a log (state, cells and server data under benchmarks/runs/D):",
        "mkdir -p benchmarks/runs",
        "nohup .venv/bin/python benchmarks/paper.py --domain D > benchmarks/runs/D.log 2>&1 &",
        "# against a running server holding the dataset:",
        ".venv/bin/python benchmarks/paper.py --domain D --server http://127.0.0.1:8000 "
        "--dataset D-bench",
        "# only the ablations of interest on the slow domains:",
        ".venv/bin/python benchmarks/paper.py --domain ant-wind --algorithms pandr,pdvf",
        "# the doc from the JSONs present:",
        ".venv/bin/python benchmarks/paper.py --report-only",
        "```",
        "",
        "The run is resumable: every computed piece (an `/adapt` answer, the returns of one "
        "policy on one variant's evaluation seeds) is a cell appended to "
        "`benchmarks/runs/<domain>/cells.jsonl`; a rerun computes only missing cells, and "
        "finished training jobs are found by (dataset, algorithm, seed, preset). "
        "`tests/benchmarks/test_paper_smoke.py` runs `--smoke` against a live server.",
        "",
        "## Protocol",
        "",
        "- Per model and test variant: 50 probe steps with a training collector (chosen by "
        "the seed, as `client run` does), `/infer-context`, one `/adapt` call (16 random "
        "starts, lr from the training config) recording every GA step's best-predicted "
        "start (`record_every=1`).",
        "- **zero-shot**: the best-predicted candidate over GA steps <= 100 (what `/adapt` "
        "with `steps=100` answers): no episodes besides the probe and the evaluation. "
        "\"z_pi after N steps\" in the GA-steps table is the same with N.",
        "- **online** (the paper's protocol): every candidate at steps 0, K, 2K, ..., 100 "
        "(K = 1 by default: every iterate) is rolled out on selection seeds, the best "
        "measured is kept and reported on the evaluation seeds (the paper reports the "
        "maximum itself, which is optimistic). `extra episodes` counts the selection "
        "episodes per adaptation. Closed-form models (pdvf, pdvf-cer, pandr-qa) have two "
        "candidates, +u1 and -u1: zero-shot takes the first, online the better.",
        "- GA-steps table: online with K = 1 over the first N steps, and zero-shot after N "
        "steps. K table: 200 GA steps, candidates at multiples of K; `last`: the candidate "
        "of step 200, no selection episodes.",
        "- Evaluation: the same reset seeds for every method and baseline on a variant. "
        "Entries are the mean over seeds of the mean over the 5 test variants, +- the "
        "sample std over seeds; for fixed policies (baselines) +- is the std over "
        "evaluation episodes averaged over variants.",
        "- Baselines: the oracle (the PPO collector trained on that test variant), every "
        "train collector on every test variant (mean: a blind pick; best per variant: a "
        "perfect pick among them), the probe collector without adaptation, a random policy.",
        "- Scores: **normalised** = (adapted - random) / (oracle - random); **captured** = "
        "(adapted - mean train collector) / (oracle - mean train collector), the share of "
        "the headroom captured. Both per seed, then mean +- std. The headroom "
        "(oracle - mean train collector) is paired by evaluation episode; where it is within "
        "2 standard errors of 0 the captured share is noise and marked so.",
        "",
    ]


def anchor_lines(all_results: Mapping[str, Mapping[str, Any]]) -> list[str]:
    lines = [
        "## Anchors: the papers' figures and ours",
        "",
        "Anchors: adaptation returns on the five test variants as reported (read off the "
        "bar charts, estimates; source: `../shared/reference/algorithm-notes.md`, the PAnDR "
        "paper's Fig. 3 and the PDVF paper). They come from gym 0.15 / mujoco-py and "
        "collectors trained for 3e6 steps: compare like with like through our own oracle. "
        "Ours: mean over seeds of the mean over test variants.",
        "",
        "| domain | " + " | ".join(ANCHOR_COLUMNS) + " | ours: PAnDR online | PAnDR zero-shot"
        " | PDVF online | PDVF zero-shot | our oracle | our mean train collector |",
        "|---|" + "---|" * (len(ANCHOR_COLUMNS) + 6),
    ]
    for domain in DOMAIN_ORDER:
        ours = ["no results yet"] + [""] * 5
        results = all_results.get(domain)
        if results is not None:
            scale = baseline_value(results, "oracle")
            algos = results["algorithms"]
            cells = []
            for algo in ("pandr", "pdvf"):
                for sel in ("online", "zero_shot"):
                    cells.append(pm(algos[algo][sel], scale) if algo in algos else "not run")
            ours = [*cells, fmt(scale, scale),
                    fmt(baseline_value(results, "train_mean"), scale)]
            if results.get("mode") == "smoke":
                ours[0] += " (smoke run: not a result)"
        lines.append(f"| {domain} | " + " | ".join(ANCHORS[domain]) + " | "
                     + " | ".join(ours) + " |")
    lines += ["", "The paper's appendix tables against ours (PAnDR, mean over the 5 test "
              "variants; the paper's over its test environments):", ""]
    lines.append("| domain | table | " + " | ".join(
        [f"{n} steps" for n in PAPER_GA_STEPS] + [f"K={k}" for k in PAPER_EVERY]) + " |")
    lines.append("|---|---|" + "---|" * (len(PAPER_GA_STEPS) + len(PAPER_EVERY)))
    for domain in DOMAIN_ORDER:
        paper_ga = np.mean(PAPER_GA_TABLE[domain], axis=0)
        paper_k = np.mean(PAPER_EVERY_TABLE[domain], axis=0)
        scale = float(paper_ga[-1])
        lines.append(f"| {domain} | paper | " + " | ".join(
            fmt(float(x), scale) for x in [*paper_ga, *paper_k]) + " |")
        pandr = all_results.get(domain, {}).get("algorithms", {}).get("pandr", {})
        if "ga_steps" in pandr:
            ga = pandr["ga_steps"]["online"]
            every = pandr["eval_every"]["K"]
            row = [fmt(ga[str(n)]["mean"], scale) for n in PAPER_GA_STEPS]
            row += [fmt(every[k]["mean"], scale) for k in PAPER_EVERY]
            lines.append(f"| {domain} | ours (online) | " + " | ".join(row) + " |")
        else:
            missing = ("no results yet" if domain not in all_results
                       else "not in this run (`--tables` left pandr out)")
            lines.append(f"| {domain} | ours | {missing} |" + " |" * 10)
    return [*lines, ""]


def selection_table(results: Mapping[str, Any], selection: str) -> list[str]:
    variants = [str(v) for v in results["test_variants"]]
    scale = baseline_value(results, "oracle")
    head = "| algorithm | seeds | " + " | ".join(f"v{v}" for v in variants) + \
        " | mean | normalised | captured |" + (" extra episodes |" if selection == "online" else "")
    lines = [head, "|---|---|" + "---|" * (len(variants) + 3 + (selection == "online"))]
    noisy = not results["baselines"]["headroom"]["significant"]
    for name, entry in results["algorithms"].items():
        data, score = entry[selection], entry["scores"][selection]
        captured = pm(score["captured"], 1.0)
        if noisy and score["captured"] is not None:
            captured += " (headroom within noise)"
        row = [name, str(len(entry["seeds"]))]
        row += [pm(data["per_variant"][v], scale) for v in variants]
        row += [pm(data, scale), pm(score["normalised"], 1.0), captured]
        if selection == "online":
            row.append(fmt(data["extra_episodes"], 10.0))
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def baseline_table(results: Mapping[str, Any]) -> list[str]:
    variants = [str(v) for v in results["test_variants"]]
    scale = baseline_value(results, "oracle")
    lines = ["| baseline | " + " | ".join(f"v{v}" for v in variants) + " | mean |",
             "|---|" + "---|" * (len(variants) + 1)]
    for name, label in BASELINE_ROWS:
        row = [fmt(baseline_per_variant(results, name, v), scale) for v in variants]
        mean = fmt(baseline_value(results, name), scale)
        lines.append(f"| {label} | " + " | ".join(row) + f" | {mean} |")
    return [*lines, ""]


def ga_lines(results: Mapping[str, Any], domain: str) -> list[str]:
    lines: list[str] = []
    scale = baseline_value(results, "oracle")
    variants = [str(v) for v in results["test_variants"]]
    for name, entry in results["algorithms"].items():
        if "ga_steps" not in entry:
            continue
        ga = entry["ga_steps"]
        steps = list(ga["online"])
        lines += [f"GA steps, {name} (rows: test variants, then the mean; online K = 1 "
                  "over the first N steps, then zero-shot after N steps):", "",
                  "| variant | " + " | ".join(f"{n} steps" for n in steps) + " |",
                  "|---|" + "---|" * len(steps)]
        for v in variants:
            lines.append(f"| v{v} | " + " | ".join(
                pm(ga["online"][n]["per_variant"][v], scale) for n in steps) + " |")
        lines.append("| mean, online | " + " | ".join(pm(ga["online"][n], scale)
                                                      for n in steps) + " |")
        lines.append("| extra episodes | " + " | ".join(
            str(ga["online"][n]["extra_episodes"]) for n in steps) + " |")
        lines.append("| mean, zero-shot | " + " | ".join(pm(ga["zero_shot"][n], scale)
                                                         for n in steps) + " |")
        lines.append("| paper (PAnDR, mean) | " + " | ".join(
            fmt(float(x), scale) for x in np.mean(PAPER_GA_TABLE[domain], axis=0)) + " |")
        every = entry["eval_every"]["K"]
        ks = list(every)
        lines += ["", f"Evaluation frequency K, {name} ({entry['eval_every']['ga_steps']} GA "
                  "steps):", "", "| variant | " + " | ".join(f"K={k}" for k in ks) + " |",
                  "|---|" + "---|" * len(ks)]
        for v in variants:
            lines.append(f"| v{v} | " + " | ".join(
                pm(every[k]["per_variant"][v], scale) for k in ks) + " |")
        lines.append("| mean | " + " | ".join(pm(every[k], scale) for k in ks) + " |")
        lines.append("| extra episodes | " + " | ".join(
            str(every[k]["extra_episodes"]) for k in ks) + " |")
        lines.append("| paper (PAnDR, mean) | " + " | ".join(
            fmt(float(x), scale) for x in np.mean(PAPER_EVERY_TABLE[domain], axis=0)) + " |")
        lines.append("")
    return lines


def domain_lines(domain: str, results: Mapping[str, Any] | None,
                 plots: Mapping[str, str]) -> list[str]:
    lines = [f"## {domain}", ""]
    if results is None:
        return [*lines, f"No results yet: `benchmarks/results/{domain}.json` does not exist "
                "(run `benchmarks/paper.py --domain " + domain + "`).", ""]
    run, base = results["run"], results["baselines"]
    head = base["headroom"]
    scale = head["oracle"]
    if results.get("mode") == "smoke":
        lines += ["**Smoke run** (smoke collection and training, 1 seed, 2 episodes): it "
                  "proves the harness, its numbers are not results.", ""]
    lines += [f"Dataset `{results['dataset']}`, collection preset "
              f"`{results['protocol']['collect_preset']}`, training preset "
              f"`{results['protocol']['train_preset']}`; {results['protocol']['episodes']} "
              f"evaluation episodes per test variant, {results['protocol']['online_episodes']} "
              "per online candidate; GA starts: "
              f"{results['protocol'].get('init', 'random')}.{stage_words(results)}", "",
              f"Command: `{run['command']}`. Wall time: {run['wall_s_total']:.0f} s over "
              f"{run['invocations']} invocation(s) ({collection_words(run)}; training jobs "
              f"ran on the server meanwhile: {fmt(training_total(results), 100.0)} s in all). "
              f"Finished {run['finished']}; {run['cells_total']} cells.", "",
              f"**Headroom**: oracle {fmt(head['oracle'], scale)} against the mean train "
              f"collector {fmt(head['train_mean'], scale)}: gap {fmt(head['gap'], scale)} "
              f"+- {fmt(head['gap_se'], scale)} (s.e., evaluation noise), "
              f"{fmt(head['share_of_oracle_minus_random'], 1.0)} of oracle - random "
              f"({fmt(head['random'], scale)}). "
              + ("The oracle is below the mean train collector: its PPO run learned less "
                 "than the average train collector did, so the oracle is no ceiling here, "
                 "normalised scores above 1 say little and the captured share (a ratio to a "
                 "negative gap) is not meaningful."
                 if head["significant"] and head["gap"] < 0 else
                 "The gap is more than 2 s.e. from zero (evaluation noise only, not PPO's)."
                 if head["significant"] else
                 "The gap is within 2 s.e. of zero: on these seeds a blind pick of a train "
                 "collector is about as good as the oracle, so gains over the train "
                 "collectors mean little here."),
              "", "Zero-shot (selection by predicted value):", "",
              *selection_table(results, "zero_shot"),
              "Online (the paper's selection: best measured candidate):", "",
              *selection_table(results, "online"), "Baselines:", "",
              *baseline_table(results), *ga_lines(results, domain)]
    for title, path in plots.items():
        lines += [f"![{title}]({path})", ""]
    return lines


def stage_words(results: Mapping[str, Any]) -> str:
    """The training steps per stage the models recorded (presets change between runs)."""
    steps = {name: entry["train_steps"] for name, entry in results["algorithms"].items()
             if entry.get("train_steps")}
    if not steps:
        return (" This run predates the record of training settings in the JSON: its models'"
                " configs on the benchmark's server hold them.")
    distinct = {tuple(sorted(s.items())) for s in steps.values()}
    if len(distinct) != 1:
        return ""
    (pairs,) = distinct
    words = ", ".join(f"{value} {name.removesuffix('_steps').replace('_', ' ')}"
                      for name, value in pairs if value is not None)
    return f" Training steps per stage: {words}."


def collection_words(run: Mapping[str, Any]) -> str:
    if run.get("collect_wall_s") is None:
        return "the dataset was collected before, outside these invocations"
    return f"collection inside them: {run['collect_wall_s']:.0f} s"


def training_total(results: Mapping[str, Any]) -> float | None:
    seconds = [t for entry in results["algorithms"].values()
               for t in entry["train_s"].values() if t is not None]
    return float(sum(seconds)) if seconds else None


def render(all_results: Mapping[str, Mapping[str, Any]],
           plots: Mapping[str, Mapping[str, str]]) -> str:
    lines = header_lines() + anchor_lines(all_results)
    for domain in DOMAIN_ORDER:
        lines += domain_lines(domain, all_results.get(domain), plots.get(domain, {}))
    return "\n".join(lines).rstrip() + "\n"


# Plots


def bars_plot(results: Mapping[str, Any], path: Path) -> None:
    import matplotlib.pyplot as plt

    variants = [str(v) for v in results["test_variants"]]
    groups = [*(f"v{v}" for v in variants), "mean"]
    algos = list(results["algorithms"])
    names = [*algos, *(label.split(" (")[0] for _, label in BASELINE_ROWS)]
    fig, axes = plt.subplots(2, 1, figsize=(max(8, 1.1 * len(groups) * len(names) / 4), 7.5),
                             sharey=True)
    width = 0.8 / len(names)
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, len(names)))
    for ax, selection in zip(axes, ("zero_shot", "online"), strict=True):
        for i, name in enumerate(names):
            if name in results["algorithms"]:
                data = results["algorithms"][name][selection]
                heights = [data["per_variant"][v]["mean"] for v in variants] + [data["mean"]]
                errors = [data["per_variant"][v]["std"] for v in variants] + [data["std"]]
            else:
                key = BASELINE_ROWS[i - len(algos)][0]
                heights = [baseline_per_variant(results, key, v) for v in variants]
                heights.append(baseline_value(results, key))
                errors = [0.0] * len(heights)
            x = np.arange(len(groups)) + (i - len(names) / 2 + 0.5) * width
            ax.bar(x, heights, width, yerr=errors, label=name, color=colours[i],
                   hatch="//" if name not in results["algorithms"] else None, capsize=1.5)
        ax.set_xticks(np.arange(len(groups)), groups)
        ax.set_title(f"{results['domain']}: {selection.replace('_', '-')} selection")
        ax.set_ylabel("return")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, ncol=min(len(names), 7), fontsize=7, loc="upper center")
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ga_plot(results: Mapping[str, Any], path: Path) -> bool:
    import matplotlib.pyplot as plt

    tabled = {n: e for n, e in results["algorithms"].items() if "ga_steps" in e}
    if not tabled:
        return False
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for name, entry in tabled.items():
        for selection, style in (("online", "-o"), ("zero_shot", "--s")):
            rows = entry["ga_steps"][selection]
            steps = [int(n) for n in rows]
            means = np.array([rows[n]["mean"] for n in rows])
            stds = np.array([rows[n]["std"] for n in rows])
            ax.plot(steps, means, style, label=f"{name} {selection.replace('_', '-')}")
            ax.fill_between(steps, means - stds, means + stds, alpha=0.15)
    for key, colour in (("oracle", "k"), ("train_mean", "grey"), ("random", "r")):
        ax.axhline(baseline_value(results, key), color=colour, lw=0.8, ls=":", label=key)
    ax.set_xscale("log")
    ax.set_xlabel("GA steps")
    ax.set_ylabel("return (mean over test variants)")
    ax.set_title(f"{results['domain']}: return against GA steps")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def pca_2d(points: np.ndarray) -> np.ndarray:
    """Projection on the first two principal components (fewer if the data has fewer)."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    projected = centred @ vt[:2].T
    if projected.shape[1] < 2:
        projected = np.hstack([projected, np.zeros((len(points), 2 - projected.shape[1]))])
    return projected


def z_e_plot(results: Mapping[str, Any], path: Path) -> bool:
    import matplotlib.pyplot as plt

    sets = results.get("z_e") or {}
    if not sets:
        return False
    fig, axes = plt.subplots(1, len(sets), figsize=(5.5 * len(sets), 4.5), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for ax, (name, data) in zip(axes[0], sets.items(), strict=True):
        points = data["points"]
        xy = pca_2d(np.array([p["z_e"] for p in points], dtype=np.float64))
        for variant in sorted({p["variant"] for p in points}):
            mask = np.array([p["variant"] == variant for p in points])
            split = next(p["split"] for p in points if p["variant"] == variant)
            ax.scatter(xy[mask, 0], xy[mask, 1], color=cmap(variant % 20), s=22,
                       marker="o" if split == "train" else "X",
                       label=f"v{variant}" + (" (test)" if split == "test" else ""))
        ax.set_title(f"{results['domain']}: z_e of {name} (model {data['model']}), PCA")
        ax.set_xlabel("PC 1")
        ax.set_ylabel("PC 2")
    axes[0][-1].legend(fontsize=6, ncol=2, bbox_to_anchor=(1.02, 1), loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_plots(results: Mapping[str, Any], plot_dir: Path, relative: str) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    plot_dir.mkdir(parents=True, exist_ok=True)
    domain = results["domain"]
    made = {}
    bars_plot(results, plot_dir / f"{domain}-bars.png")
    made["returns per test variant"] = f"{relative}/{domain}-bars.png"
    if ga_plot(results, plot_dir / f"{domain}-ga-steps.png"):
        made["return against GA steps"] = f"{relative}/{domain}-ga-steps.png"
    if z_e_plot(results, plot_dir / f"{domain}-z_e.png"):
        made["z_e, 2-D PCA, coloured by variant"] = f"{relative}/{domain}-z_e.png"
    return made


def write_doc(results_dir: Path, doc: Path) -> str:
    """docs/results.md (and its PNGs beside it, in docs/results/) from every JSON present."""
    all_results = load_results(results_dir)
    plot_dir = doc.parent / doc.stem
    plots = {d: write_plots(r, plot_dir, doc.stem) for d, r in all_results.items()}
    text = render(all_results, plots)
    doc.parent.mkdir(parents=True, exist_ok=True)
    tmp = doc.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(doc)
    return text


def check_domains(names: Sequence[str]) -> None:
    unknown = set(names) - set(DOMAINS)
    if unknown:
        raise ValueError(f"domains: unknown {sorted(unknown)}")


check_domains(DOMAIN_ORDER)
