"""Which /adapt requests run on the event loop (short) and which in a worker thread."""

from __future__ import annotations

from server.api.adaptation import adapt_work
from server.settings import Settings
from shared.training_schemas import AdaptIn


def request(**fields) -> AdaptIn:
    return AdaptIn(model=1, z_e=[0.0] * 8, initial_states=[[0.0, 0.0]], **fields)


def test_adapt_work_is_steps_times_starts_times_states() -> None:
    assert adapt_work(request()) == 100 * 16  # defaults: 100 steps, the presets' 16 starts
    assert adapt_work(request(steps=200, starts=4)) == 800
    many = AdaptIn(model=1, z_e=[0.0] * 8, initial_states=[[0.0, 0.0]] * 5, steps=100, starts=16)
    assert adapt_work(many) == 8000
    assert adapt_work(request(steps=0)) == 0


def test_the_default_limit_keeps_the_benchmark_request_inline_and_big_ones_off_the_loop(
    monkeypatch,
) -> None:
    monkeypatch.delenv("PANDR_INLINE_ADAPT_WORK", raising=False)
    limit = Settings().inline_adapt_work
    assert adapt_work(request()) <= limit < adapt_work(request(steps=1000, starts=256))
    monkeypatch.setenv("PANDR_INLINE_ADAPT_WORK", "0")
    assert Settings().inline_adapt_work == 0
