"""Training budgets of the learning tests."""

from __future__ import annotations

# The smoke preset's stages cut to a few steps each (a third of its cost): the same code,
# every stage, loss, metric and progress report of it, run fewer times. For what needs no
# more steps: a model's structure and answers, finite losses, determinism, reports; not
# for how well it learnt.
SHORT = {
    "segment_length": 20,
    "joint_pretrain_steps": 5,
    "representation_steps": 10,
    "value_steps": 10,
    "metric_club_steps": 10,
    "world_model_steps": 10,
}
