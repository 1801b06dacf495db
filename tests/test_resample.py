"""Inputs onto the tick (apest.core.resample): the block form is the streaming one, bit for bit,
and the streaming one's values by hand. Hypothesis' search of streams and the replays with
``can.resample = "linear"`` are in tests/test_resample_slow.py: too slow to run for each of
mutmut's mutants (tests/mutants/mutation.py runs this file)."""

from __future__ import annotations

import math
import random
import warnings
from dataclasses import replace

import numpy as np
import pytest

from apest.config import ConfigError, parse_config
from apest.core.resample import BlockState, Resampler, place, resample_block


def _same(a: list[float], b: list[float]) -> bool:
    """Bit for bit, NaN for NaN."""
    pairs = zip(a, b, strict=True) if len(a) == len(b) else None
    return pairs is not None and all(x == y or (x != x and y != y) for x, y in pairs)


def _block_form_equals_sample_by_sample(
    items: list[tuple[str, float, float]], cuts: list[int], delay: float, linear: bool
) -> None:
    """The stream fed to a Resampler sample by sample, and cut into blocks for
    resample_block (with the block's searches done by it and handed to it by place):
    the same values and times at every tick, bit for bit, with no warning, and at each
    block's end the same state (what the bulk replay hands the streaming one)."""
    r = Resampler(1, [linear], delay)
    v, t = [0.0], [0.0]
    state = BlockState()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the block form's 0/0 and inf/inf are silent
        for a, b in zip([0, *cuts], [*cuts, len(items)], strict=True):
            block = items[a:b]
            want_v: list[float] = []
            want_t: list[float] = []
            frames, ticks, bounds = [], [], []
            for kind, x, value in block:
                if kind == "s":
                    r.push(0, x, value)
                    frames.append((x, value))
                else:
                    r.fill(x - delay, v, t)
                    want_v.append(v[0])
                    want_t.append(t[0])
                    ticks.append(x)
                    bounds.append(len(frames))
            arrived = np.arange(len(frames), dtype=np.int64)
            stamps = np.array([f[0] for f in frames])
            args = (np.array([f[1] for f in frames]), np.array(bounds, dtype=np.int64))
            tau = np.array(ticks) - delay
            twin = replace(state)
            placed = place(arrived, stamps, args[1], tau)
            vals, times = resample_block(state, arrived, stamps, *args, tau, linear)
            twin_v, twin_t = resample_block(twin, arrived, stamps, *args, tau, linear, placed)
            assert _same(vals.tolist(), want_v) and _same(twin_v.tolist(), want_v)
            assert times.tolist() == twin_t.tolist() == want_t
            held_t, held_v, pending_t, pending_v = r.state(0)
            assert state.held_t == held_t and _same([state.held_v], [held_v])
            assert state.pending_t.tolist() == pending_t
            assert _same(state.pending_v.tolist(), pending_v)


def test_block_form_equals_sample_by_sample_on_many_streams() -> None:
    """600 streams drawn as test_resample_slow.py's Hypothesis strategy draws them, from
    a seeded generator: ten times its examples in a third of its time (it spends most
    of its own on drawing), which matters to mutmut (it runs them for each mutant)."""
    rng = random.Random(26)
    for _ in range(600):
        items: list[tuple[str, float, float]] = []
        clock = 0.0
        for _ in range(rng.randint(1, 60)):
            if rng.random() < 0.5:
                clock += rng.choice([0.0, 0.004, 0.01, 0.02, 0.05])
                items.append(("t", clock, 0.0))
            else:
                jitter = rng.choice([0.0, 0.0, -0.001, 0.003, -0.03, 0.07])
                value = rng.uniform(-100.0, 100.0) if rng.random() < 0.9 else math.nan
                items.append(("s", clock + jitter, value))
        cuts = sorted(rng.randint(0, len(items)) for _ in range(rng.randint(0, 4)))
        _block_form_equals_sample_by_sample(
            items, cuts, rng.choice([0.0, 0.01, 0.06]), rng.random() < 0.5
        )


def test_interpolation_is_the_line_between_the_samples_around_the_tick() -> None:
    r = Resampler(2, [True, False], delay_s=0.05)
    for k in range(5):  # 20 Hz: a sample every 50 ms, v = 100 t
        r.push(0, 0.05 * k, 5.0 * k)
        r.push(1, 0.05 * k, 5.0 * k)
    v, t = [0.0, 0.0], [0.0, 0.0]
    for tick in (0.08, 0.10, 0.13):
        r.fill(tick - 0.05, v, t)
        assert v[0] == pytest.approx(100.0 * (tick - 0.05)) and t[0] == tick - 0.05
        held = math.floor(round((tick - 0.05) / 0.05, 9)) * 0.05
        assert v[1] == pytest.approx(100.0 * held) and t[1] == pytest.approx(held)
    r.fill(10.0, v, t)  # long after the last sample: held, and its own time (it goes stale)
    assert v == [20.0, 20.0] and t == [0.2, 0.2]


def test_resample_delay_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"can\.resample_delay_s = 0\.0: must be between"):
        parse_config("[can]\nresample_delay_s = 0.0\n")
    with pytest.raises(ConfigError, match=r'can\.resample = "cubic"'):
        parse_config('[can]\nresample = "cubic"\n')


def test_an_input_with_nothing_pending_does_not_stop_the_others() -> None:
    """An input no sample has reached yet reads NaN at time -inf; the inputs after it
    are filled all the same (held, and interpolated at tau)."""
    r = Resampler(3, [False, True, False], delay_s=0.05)
    assert r.delay_s == 0.05  # kept for the tick's caller, who subtracts it
    for k in range(3):
        r.push(1, 0.1 * k, 10.0 * k)
        r.push(2, 0.1 * k, 10.0 * k)
    v, t = [0.0] * 3, [0.0] * 3
    r.fill(0.15, v, t)
    assert math.isnan(v[0]) and t[0] == -math.inf
    assert v[1] == pytest.approx(15.0) and t[1] == 0.15
    assert v[2] == 10.0 and t[2] == 0.1


def test_state_is_the_held_sample_and_the_pending_ones_and_carries_on() -> None:
    """state() is the held sample and the samples arrived after it, as copies; a
    resampler given it by set_state() goes on exactly as the one it came from."""
    r = Resampler(1, [True], delay_s=0.0)
    for stamp, value in ((0.0, 1.0), (0.1, 2.0), (0.2, 4.0), (0.3, 8.0)):
        r.push(0, stamp, value)
    v, t = [0.0], [0.0]
    r.fill(0.15, v, t)
    assert r.state(0) == (0.1, 2.0, [0.2, 0.3], [4.0, 8.0])
    snapshot = r.state(0)
    snapshot[2].append(9.0)  # copies: the resampler's own samples stay as they are
    snapshot[3].append(9.0)
    assert r.state(0) == (0.1, 2.0, [0.2, 0.3], [4.0, 8.0])
    twin = Resampler(1, [True], delay_s=0.0)
    twin.set_state(0, *r.state(0))
    for tau in (0.25, 0.3, 0.5):
        a_v, a_t, b_v, b_t = [0.0], [0.0], [0.0], [0.0]
        r.fill(tau, a_v, a_t)
        twin.fill(tau, b_v, b_t)
        assert (a_v, a_t) == (b_v, b_t)
    assert r.state(0) == twin.state(0) == (0.3, 8.0, [], [])


def test_a_state_with_stamps_out_of_order_is_searched_in_arrival_order() -> None:
    """Pending samples whose stamps fall (a bus that reorders) given by set_state(): the
    value is the latest-arrived sample stamped by tau, not a search of sorted stamps."""
    r = Resampler(1, [False], delay_s=0.0)
    r.set_state(0, -math.inf, math.nan, [0.3, 0.1], [5.0, 7.0])
    v, t = [0.0], [0.0]
    r.fill(0.2, v, t)
    assert (v, t) == ([7.0], [0.1])
    assert r.state(0) == (0.1, 7.0, [], [])
