"""The link impairment model against its definition, with fixed seeds.

Rates are checked with tolerances of four to five standard deviations (or a
test's p-value above 1e-3) over enough datagrams that a model off by a few
percent fails; a fixed seed makes each check repeat exactly.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections import Counter
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from scipy import stats

from formation.config_loading import ConfigError, validate
from mavlink_dialect.codec import DecodeErrorKind, MavCodec
from mavlink_dialect.framing import HEADER_LEN
from mavlink_dialect.generated import formation as mavlink
from sitl_plant.impairment import DELAY_BIN_S, ImpairmentConfig, LinkImpairment

ID = struct.Struct(">I")
LOSS_KEYS = ("lost_random", "lost_burst", "lost_queue", "lost_outage")


def make(seed: int = 0, **config: Any) -> LinkImpairment:
    return LinkImpairment(ImpairmentConfig.model_validate(config), np.random.default_rng(seed))


def numbered(i: int, size: int = 8) -> bytes:
    """A datagram that says which one it is."""
    return ID.pack(i) + bytes(size - ID.size)


def ident(data: bytes) -> int:
    value: int = ID.unpack_from(data)[0]
    return value


def tagged(i: int) -> bytes:
    """A datagram that still says which one it is after one bit is flipped (three votes)."""
    return ID.pack(i) * 3


def tag(data: bytes) -> int:
    a, b, c = struct.unpack(">III", data)
    return int(a if a in (b, c) else b)


def drain(link: LinkImpairment) -> list[tuple[float, bytes]]:
    """Every pending datagram with the time it is delivered, polling exactly at due times."""
    out: list[tuple[float, bytes]] = []
    while (due_s := link.next_due_s()) is not None:
        out.extend((due_s, data) for data in link.deliver(due_s))
    return out


def send_all(link: LinkImpairment, n: int, period_s: float = 0.0, size: int = 8) -> None:
    for i in range(n):
        link.send(numbered(i, size), i * period_s)


def count(link: LinkImpairment, key: str) -> int:
    value = link.counters()[key]
    assert isinstance(value, int)
    return value


def delays_by_id(
    deliveries: list[tuple[float, bytes]], period_s: float
) -> tuple[list[int], np.ndarray[Any, np.dtype[np.float64]]]:
    ids = [ident(data) for _, data in deliveries]
    delays = np.array([t - i * period_s for (t, _), i in zip(deliveries, ids, strict=True)])
    return ids, delays


def inversions(ids: list[int]) -> int:
    return sum(1 for a, b in itertools.pairwise(ids) if b < a)


# -- loss -------------------------------------------------------------------------


@pytest.mark.parametrize("p", [0.05, 0.2, 0.5])
def test_bernoulli_loss_is_binomial_and_memoryless(p: float) -> None:
    n = 40_000
    link = make(seed=11, loss=p)
    send_all(link, n)
    kept = {ident(data) for data in link.deliver(0.0)}
    lost = [i not in kept for i in range(n)]
    assert count(link, "lost_random") == n - len(kept)
    assert stats.binomtest(sum(lost), n, p).pvalue > 1e-3
    after_loss = [b for a, b in itertools.pairwise(lost) if a]
    assert stats.binomtest(sum(after_loss), len(after_loss), p).pvalue > 1e-3


@pytest.mark.parametrize(("p", "delivered"), [(0.0, 1000), (1.0, 0)])
def test_certain_loss_or_none(p: float, delivered: int) -> None:
    link = make(loss=p)
    send_all(link, 1000)
    assert len(link.deliver(0.0)) == delivered


def loss_runs(lost: list[bool]) -> list[int]:
    runs, current = [], 0
    for is_lost in lost:
        if is_lost:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    return runs


@pytest.mark.parametrize(("p_enter", "p_exit"), [(0.01, 0.2), (0.05, 0.5), (0.002, 0.05)])
def test_gilbert_elliott_mean_burst_is_one_over_p_exit(p_enter: float, p_exit: float) -> None:
    n = 150_000
    link = make(seed=5, burst={"p_enter": p_enter, "p_exit": p_exit})
    send_all(link, n)
    kept = {ident(data) for data in link.deliver(0.0)}
    lost = [i not in kept for i in range(n)]
    assert count(link, "lost_burst") == sum(lost)

    runs = loss_runs(lost)
    mean_burst = 1 / p_exit
    burst_sd = math.sqrt(1 - p_exit) / p_exit
    assert abs(np.mean(runs) - mean_burst) < 4.5 * burst_sd / math.sqrt(len(runs))

    stationary = p_enter / (p_enter + p_exit)
    # Variance of the mean of a two-state Markov chain with eigenvalue lam.
    lam = 1 - p_enter - p_exit
    sd = math.sqrt(stationary * (1 - stationary) / n * (1 + lam) / (1 - lam))
    assert abs(sum(lost) / n - stationary) < 4.5 * sd


def test_gilbert_elliott_partial_losses_in_both_states_count_as_burst() -> None:
    n = 150_000
    p_enter, p_exit, in_burst, outside = 0.02, 0.1, 0.5, 0.1
    link = make(
        seed=3,
        burst={
            "p_enter": p_enter,
            "p_exit": p_exit,
            "loss_in_burst": in_burst,
            "loss_outside": outside,
        },
    )
    send_all(link, n)
    delivered = len(link.deliver(0.0))
    bad = p_enter / (p_enter + p_exit)
    expected = bad * in_burst + (1 - bad) * outside
    assert count(link, "lost_burst") == n - delivered
    assert count(link, "lost_random") == 0
    assert abs((n - delivered) / n - expected) < 0.1 * expected


# -- delay and order ----------------------------------------------------------------


def test_delay_is_uniform_on_delay_plus_minus_jitter() -> None:
    n, period_s, delay_s, jitter_s = 6000, 0.001, 0.03, 0.02
    link = make(seed=2, delay_s=delay_s, jitter_s=jitter_s)
    send_all(link, n // 2, period_s)
    early = drain(link)
    assert link.counters()["delay_s"] is not None
    for i in range(n // 2, n):
        link.send(numbered(i), i * period_s)
    deliveries = early + drain(link)

    ids, delays = delays_by_id(deliveries, period_s)
    assert sorted(ids) == list(range(n))
    low, high = delay_s - jitter_s, delay_s + jitter_s
    assert low - 1e-12 <= delays.min() < low + 0.001
    assert high - 0.001 < delays.max() <= high + 1e-12
    assert abs(delays.mean() - delay_s) < 4 * (2 * jitter_s / math.sqrt(12)) / math.sqrt(n)
    assert stats.kstest(delays, stats.uniform(low, 2 * jitter_s).cdf).pvalue > 1e-3

    summary = link.counters()["delay_s"]
    assert isinstance(summary, dict)
    assert summary["max"] == pytest.approx(delays.max())
    # percentiles to the bin (DELAY_BIN_S), the maximum exact
    assert summary["p50"] == pytest.approx(np.percentile(delays, 50), abs=DELAY_BIN_S)
    assert summary["p99"] == pytest.approx(np.percentile(delays, 99), abs=DELAY_BIN_S)


def test_delay_without_jitter_is_exact_and_ties_keep_send_order() -> None:
    link = make(delay_s=0.25)
    for i in range(10):
        link.send(numbered(i), 1.0)
    assert link.deliver(1.2499) == []
    assert link.next_due_s() == pytest.approx(1.25)
    assert [ident(d) for d in link.deliver(1.25)] == list(range(10))


def test_jitter_beyond_the_delay_is_clamped_at_zero() -> None:
    n, period_s, delay_s, jitter_s = 6000, 0.001, 0.01, 0.03
    link = make(seed=4, delay_s=delay_s, jitter_s=jitter_s)
    send_all(link, n, period_s)
    _, delays = delays_by_id(drain(link), period_s)
    assert delays.min() >= -1e-12
    clamped = np.count_nonzero(delays < 1e-12)
    share = (jitter_s - delay_s) / (2 * jitter_s)
    assert stats.binomtest(int(clamped), n, share).pvalue > 1e-3


def test_jitter_reorders_and_keep_order_only_bunches() -> None:
    n, period_s = 3000, 0.001
    config = {"delay_s": 0.03, "jitter_s": 0.02}
    free = make(seed=9, **config)
    held = make(seed=9, keep_order=True, **config)
    send_all(free, n, period_s)
    send_all(held, n, period_s)
    free_out, held_out = drain(free), drain(held)

    free_ids = [ident(d) for _, d in free_out]
    assert inversions(free_ids) > n // 10
    assert [ident(d) for _, d in held_out] == list(range(n))
    # The same draws, each held until the one before it is due: a running maximum.
    due_free = dict(zip(free_ids, (t for t, _ in free_out), strict=True))
    running = np.maximum.accumulate([due_free[i] for i in range(n)])
    assert [t for t, _ in held_out] == pytest.approx(list(running), abs=2e-9)


# -- duplication and corruption -----------------------------------------------------


def test_duplicates_are_identical_copies_at_their_own_rate_and_delay() -> None:
    n, p = 30_000, 0.1
    link = make(seed=6, duplicate=p, corrupt=0.5, delay_s=0.02, jitter_s=0.01)
    for i in range(n):
        link.send(tagged(i), i * 0.001)
    deliveries = drain(link)
    copies = Counter(tag(d) for _, d in deliveries)
    twice = [i for i, c in copies.items() if c == 2]

    assert set(copies.values()) == {1, 2}
    assert len(twice) == count(link, "duplicated")
    assert count(link, "delivered") == n + len(twice) == len(deliveries)
    assert stats.binomtest(len(twice), n, p).pvalue > 1e-3
    by_id: dict[int, list[tuple[float, bytes]]] = {}
    for t, data in deliveries:
        by_id.setdefault(tag(data), []).append((t, data))
    pairs = [by_id[i] for i in twice]
    assert all(a[1] == b[1] for a, b in pairs)
    assert sum(a[1] != tagged(i) for i, (a, _) in zip(twice, pairs, strict=True)) > len(pairs) // 3
    assert sum(a[0] != b[0] for a, b in pairs) > 0.95 * len(pairs)


def hamming(a: bytes, b: bytes) -> int:
    return sum((x ^ y).bit_count() for x, y in zip(a, b, strict=True))


def test_corruption_flips_exactly_one_uniformly_chosen_bit() -> None:
    n, size = 16_000, 16
    rng = np.random.default_rng(1)
    originals = [rng.bytes(size) for _ in range(n)]
    link = make(seed=8, corrupt=1.0)
    for data in originals:
        link.send(data, 0.0)
    delivered = link.deliver(0.0)

    assert count(link, "corrupted") == n
    assert all(hamming(a, b) == 1 for a, b in zip(originals, delivered, strict=True))
    positions = [
        int.from_bytes(a, "big") ^ int.from_bytes(b, "big")
        for a, b in zip(originals, delivered, strict=True)
    ]
    bits = Counter(p.bit_length() - 1 for p in positions)
    observed = [bits.get(bit, 0) for bit in range(8 * size)]
    assert stats.chisquare(observed).pvalue > 1e-3


def test_corruption_probability_and_untouched_datagrams() -> None:
    n, p = 20_000, 0.3
    link = make(seed=10, corrupt=p)
    originals = [numbered(i, 12) for i in range(n)]
    for data in originals:
        link.send(data, 0.0)
    distances = [hamming(a, b) for a, b in zip(originals, link.deliver(0.0), strict=True)]
    assert set(distances) == {0, 1}
    assert sum(distances) == count(link, "corrupted")
    assert stats.binomtest(sum(distances), n, p).pvalue > 1e-3


def test_a_corrupted_mavlink_frame_is_rejected_by_the_receiver() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(255, 190)
    link = make(seed=12, corrupt=1.0)
    frames = []
    for i in range(400):
        heartbeat = mavlink.MAVLink_heartbeat_message(1, 12, 0x81, 1000 + i, 4, 3)
        frames.append(sender.encode(heartbeat))
    assert receiver.decode(frames[0]).messages  # sound frames decode
    for frame in frames:
        link.send(frame, 0.0)
    crc_covered = 0
    for frame, corrupted in zip(frames, link.deliver(0.0), strict=True):
        decoded = receiver.decode(corrupted)
        assert not decoded.messages
        assert decoded.errors
        flipped_byte = next(
            i for i, (a, b) in enumerate(zip(frame, corrupted, strict=True)) if a != b
        )
        # compat flags, sequence, system, component, payload, checksum: only the CRC can tell.
        if flipped_byte in (3, 4, 5, 6) or flipped_byte >= HEADER_LEN:
            crc_covered += 1
            assert [e.kind for e in decoded.errors] == [DecodeErrorKind.BAD_CRC]
    assert crc_covered > len(frames) // 2
    assert receiver.messages_received == 1
    assert receiver.error_counts[DecodeErrorKind.BAD_CRC] >= crc_covered


# -- token bucket -------------------------------------------------------------------


def test_token_bucket_departures_closed_form() -> None:
    link = make(rate_bytes_s=1000.0, bucket_bytes=1500)
    for i in range(3):
        link.send(numbered(i, 1000), 0.0)
    link.send(numbered(3, 1000), 10.0)  # the bucket has refilled to its depth
    assert [t for t, _ in drain(link)] == pytest.approx([0.0, 0.5, 1.5, 10.0])

    big = make(rate_bytes_s=1000.0, bucket_bytes=100)
    big.send(numbered(0, 300), 0.0)  # larger than the bucket: waits for the whole deficit
    big.send(numbered(1, 50), 0.0)
    assert [t for t, _ in drain(big)] == pytest.approx([0.2, 0.25])


def test_token_bucket_delay_adds_after_departure() -> None:
    link = make(rate_bytes_s=1000.0, bucket_bytes=1000, delay_s=0.1)
    link.send(numbered(0, 1000), 0.0)
    link.send(numbered(1, 500), 0.0)
    assert [t for t, _ in drain(link)] == pytest.approx([0.1, 0.6])
    summary = link.counters()["delay_s"]
    assert isinstance(summary, dict)
    assert summary["max"] == pytest.approx(0.6)


def test_saturated_token_bucket_carries_its_rate() -> None:
    rate, bucket, queue, size, period_s = 20_000.0, 1500, 4000, 200, 0.005  # offered: 2x rate
    link = make(rate_bytes_s=rate, bucket_bytes=bucket, queue_bytes=queue)
    delivered_bytes, window_bytes = 0, 0
    steps = 12_000  # 60 s
    for i in range(steps):
        now_s = i * period_s
        link.send(numbered(i, size), now_s)
        out = link.deliver(now_s)
        delivered_bytes += size * len(out)
        if now_s >= 10.0:
            window_bytes += size * len(out)
        assert delivered_bytes <= bucket + rate * now_s + 1e-6
        assert size * link.pending() <= queue
    window_s = (steps - 1) * period_s - 10.0
    assert window_bytes / window_s == pytest.approx(rate, rel=0.01)
    assert count(link, "lost_queue") == pytest.approx(steps / 2, rel=0.02)


@settings(max_examples=60, deadline=None)
@given(
    rate=st.floats(100.0, 50_000.0),
    bucket=st.integers(1, 3000),
    queue=st.integers(1, 5000),
    traffic=st.lists(
        st.tuples(st.integers(1, 1500), st.floats(0.0, 0.05)), min_size=1, max_size=200
    ),
)
def test_queue_is_drop_tail_and_bounded(
    rate: float, bucket: int, queue: int, traffic: list[tuple[int, float]]
) -> None:
    link = make(rate_bytes_s=rate, bucket_bytes=bucket, queue_bytes=queue)
    now_s = 0.0
    accepted: list[int] = []
    delivered_ids: list[int] = []
    sizes: dict[int, int] = {}
    for i, (size, gap_s) in enumerate(traffic):
        now_s += gap_s
        delivered_ids += [ident(d) for d in link.deliver(now_s)]
        waiting = sum(sizes[j] for j in accepted[len(delivered_ids) :])
        dropped_before = count(link, "lost_queue")
        link.send(numbered(i, max(size, ID.size)), now_s)
        sizes[i] = max(size, ID.size)
        if count(link, "lost_queue") > dropped_before:
            assert waiting + sizes[i] > queue  # dropped only when it does not fit
        else:
            accepted.append(i)
        delivered_ids += [ident(d) for d in link.deliver(now_s)]
        assert sum(sizes[j] for j in accepted[len(delivered_ids) :]) <= queue
    delivered_ids += [ident(d) for _, d in drain(link)]
    assert delivered_ids == accepted  # FIFO: the tail is what gets dropped


# -- ideal link and outages -----------------------------------------------------------


@pytest.mark.parametrize(
    ("config", "ideal"),
    [
        ({}, True),
        ({"keep_order": True, "bucket_bytes": 10, "queue_bytes": 10}, True),
        ({"burst": {"p_enter": 0.0, "p_exit": 0.5}}, True),
        ({"burst": {"p_enter": 0.0, "p_exit": 0.5, "loss_outside": 0.1}}, False),
        ({"burst": {"p_enter": 0.1, "p_exit": 0.5}}, False),
        ({"loss": 0.01}, False),
        ({"delay_s": 0.01}, False),
        ({"jitter_s": 0.01}, False),
        ({"duplicate": 0.01}, False),
        ({"corrupt": 0.01}, False),
        ({"rate_bytes_s": 1e9}, False),
    ],
)
def test_ideal_means_nothing_happens(config: dict[str, Any], ideal: bool) -> None:
    assert ImpairmentConfig.model_validate(config).ideal is ideal


def test_ideal_link_delivers_everything_at_once_unchanged_without_drawing() -> None:
    rng = np.random.default_rng(0)
    before = rng.bit_generator.state
    link = LinkImpairment(ImpairmentConfig(), rng)
    datagrams = [numbered(i, ID.size + i) for i in range(100)]
    for data in datagrams:
        link.send(data, 3.0)
    assert link.pending() == 100
    assert link.next_due_s() == 3.0
    assert link.deliver(3.0) == datagrams
    assert link.pending() == 0
    assert link.next_due_s() is None
    assert link.deliver(4.0) == []
    assert rng.bit_generator.state == before
    counters = link.counters()
    assert counters["sent"] == counters["delivered"] == 100
    assert all(counters[k] == 0 for k in (*LOSS_KEYS, "duplicated", "corrupted"))
    assert counters["delay_s"] == {"p50": 0.0, "p99": 0.0, "max": 0.0}


def test_no_delivery_counters_are_none() -> None:
    link = make(loss=1.0)
    link.send(b"x", 0.0)
    assert link.deliver(1.0) == []
    assert link.counters()["delay_s"] == {"p50": None, "p99": None, "max": None}


def test_outage_drops_counts_and_draws_nothing() -> None:
    config = {
        "loss": 0.2,
        "burst": {"p_enter": 0.05, "p_exit": 0.3},
        "jitter_s": 0.01,
        "delay_s": 0.02,
        "duplicate": 0.1,
        "corrupt": 0.1,
    }
    with_outages, without = make(seed=4, **config), make(seed=4, **config)
    outages = 0
    for i in range(3000):
        if i % 3 == 0:
            with_outages.send(numbered(i), i * 0.001, outage=True)
            outages += 1
        else:
            with_outages.send(numbered(i), i * 0.001)
            without.send(numbered(i), i * 0.001)
    assert drain(with_outages) == drain(without)
    assert count(with_outages, "lost_outage") == outages
    assert count(with_outages, "sent") == count(without, "sent") + outages


# -- determinism ------------------------------------------------------------------


def impaired_run(seed: int) -> list[tuple[float, bytes]]:
    link = make(
        seed=seed,
        loss=0.1,
        burst={"p_enter": 0.02, "p_exit": 0.3, "loss_in_burst": 0.8, "loss_outside": 0.01},
        delay_s=0.02,
        jitter_s=0.015,
        duplicate=0.05,
        corrupt=0.05,
        rate_bytes_s=30_000.0,
        queue_bytes=2000,
    )
    out: list[tuple[float, bytes]] = []
    for i in range(5000):
        now_s = i * 0.002
        link.send(numbered(i, 40 + i % 60), now_s)
        out.extend((now_s, d) for d in link.deliver(now_s))
    return out + drain(link)


def test_same_seed_repeats_exactly_and_another_seed_differs() -> None:
    first = impaired_run(21)
    assert first == impaired_run(21)
    assert first != impaired_run(22)


# -- configuration ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "path"),
    [
        ({"loss": 1.5}, "loss"),
        ({"loss": -0.1}, "loss"),
        ({"loss": math.nan}, "loss"),
        ({"loss": "0.1"}, "loss"),
        ({"delay_s": -0.01}, "delay_s"),
        ({"jitter_s": -0.01}, "jitter_s"),
        ({"jitter_s": math.inf}, "jitter_s"),
        ({"keep_order": 1}, "keep_order"),
        ({"duplicate": 1.01}, "duplicate"),
        ({"corrupt": -1.0}, "corrupt"),
        ({"rate_bytes_s": 0.0}, "rate_bytes_s"),
        ({"bucket_bytes": 0}, "bucket_bytes"),
        ({"bucket_bytes": 1500.5}, "bucket_bytes"),
        ({"queue_bytes": -1}, "queue_bytes"),
        ({"lossy": 0.1}, "lossy"),
        ({"burst": {"p_exit": 0.5}}, "burst.p_enter"),
        ({"burst": {"p_enter": 0.1, "p_exit": 0.0}}, "burst.p_exit"),
        ({"burst": {"p_enter": 1.1, "p_exit": 0.5}}, "burst.p_enter"),
        ({"burst": {"p_enter": 0.1, "p_exit": 0.5, "loss_in_burst": 2.0}}, "burst.loss_in_burst"),
        ({"burst": {"p_enter": 0.1, "p_exit": 0.5, "loss_outside": -0.5}}, "burst.loss_outside"),
        ({"burst": {"p_enter": 0.1, "p_exit": 0.5, "length": 3}}, "burst.length"),
    ],
)
def test_bad_configuration_is_refused_with_its_key_path(data: dict[str, Any], path: str) -> None:
    with pytest.raises(ValidationError):
        ImpairmentConfig.model_validate(data)
    with pytest.raises(ConfigError) as refused:
        validate(ImpairmentConfig, data, "scenario.yaml")
    assert str(refused.value).startswith(f"scenario.yaml: {path}: ")


# -- properties -------------------------------------------------------------------

probability = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))
configs = st.fixed_dictionaries(
    {},
    optional={
        "loss": probability,
        "burst": st.fixed_dictionaries(
            {"p_enter": probability, "p_exit": st.floats(0.01, 1.0)},
            optional={"loss_in_burst": probability, "loss_outside": probability},
        ),
        "delay_s": st.floats(0.0, 0.1),
        "jitter_s": st.floats(0.0, 0.1),
        "keep_order": st.booleans(),
        "duplicate": probability,
        "corrupt": probability,
        "rate_bytes_s": st.floats(100.0, 1e5),
        "bucket_bytes": st.integers(1, 3000),
        "queue_bytes": st.integers(1, 5000),
    },
)
operations = st.lists(
    st.one_of(
        st.tuples(st.just("send"), st.integers(0, 300), st.booleans()),
        st.tuples(st.just("wait"), st.floats(0.0, 0.05), st.booleans()),
    ),
    max_size=120,
)


@settings(max_examples=150, deadline=None)
@given(config=configs, ops=operations, seed=st.integers(0, 2**32 - 1))
def test_every_datagram_is_accounted_for_and_delivered_in_due_order(
    config: dict[str, Any], ops: list[tuple[str, Any, bool]], seed: int
) -> None:
    link = make(seed, **config)
    now_s, i, delivered = 0.0, 0, []
    for op, value, flag in ops:
        if op == "send":
            link.send(numbered(i, ID.size + value), now_s, outage=flag)
            i += 1
        else:
            now_s += value
            due_s = link.next_due_s()
            out = link.deliver(now_s)
            assert bool(out) == (due_s is not None and due_s <= now_s + 1e-9)
            after = link.next_due_s()
            assert after is None or after > now_s + 1e-9
            delivered += [ident(d) for d in out]
        lost = sum(count(link, k) for k in LOSS_KEYS)
        assert count(link, "sent") == i
        assert count(link, "sent") + count(link, "duplicated") == (
            count(link, "delivered") + link.pending() + lost
        )
    rest = drain(link)
    assert [t for t, _ in rest] == sorted(t for t, _ in rest)
    if config.get("keep_order") and not config.get("corrupt"):
        delivered += [ident(d) for _, d in rest]
        assert delivered == sorted(delivered)
