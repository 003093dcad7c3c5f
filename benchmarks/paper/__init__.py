"""The paper's comparison on our stack: `python -m benchmarks.paper --domain D` (cli.py).

- harness.py: the plan, the resumable cell store, the Harness (collect, train, baselines,
  adapt, V's ranking of the train collectors);
- evaluation.py: many policies rolled out in lockstep;
- scores.py: selections, aggregation, normalised scores, ranking diagnostics;
- stats.py: interval estimates (rliable): IQM, stratified-bootstrap CIs, P(X > Y);
- results.py: the benchmark JSON's pieces; report.py: docs/results.md and its plots;
- anchors.json: the papers' figures, as data with their source.
"""
