"""Collection: PPO collectors per variant and their rollouts into an offline dataset.

`client collect` (client/commands/collect.py) drives `runner.collect`; see docs/collection.md.
"""
