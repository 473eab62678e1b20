"""Link impairment: what one direction of one link does to the datagrams it carries.

A pure object, in the sans-I/O style of the endpoints: datagrams and
simulation time in (``send(data, now_s)``), deliveries out
(``deliver(now_s)``, ``next_due_s()``). It never touches a socket or a clock,
so lockstep and real time share one definition, and its randomness comes from
the ``numpy.random.Generator`` it is given -- one per link, owned by the link
(uniforms are drawn from it in blocks, so nothing else may draw from it).

Each datagram's fate is decided when it is sent, in this order:

1. **Outage** (``send(..., outage=True)``): dropped, ``lost_outage``. No
   random draw, and the Gilbert-Elliott state does not move.
2. **Gilbert-Elliott** (``burst``): the two-state chain steps once (good ->
   bad with ``p_enter``, bad -> good with ``p_exit``, so a burst lasts
   ``1 / p_exit`` datagrams on average), then the datagram is lost with the
   new state's loss probability (``loss_in_burst`` or ``loss_outside``);
   either loss counts as ``lost_burst``.
3. **Bernoulli loss** (``loss``): ``lost_random``.
4. **Token bucket** (``rate_bytes_s``): the bucket starts full and fills at
   ``rate_bytes_s`` up to ``bucket_bytes``. Datagrams leave in send order, each
   when the bucket holds its size; one larger than the bucket leaves once the
   whole deficit has accrued (the bucket is then empty). A datagram that would
   have to wait is dropped (``lost_queue``) if the bytes already waiting at
   ``now_s`` plus its own would exceed ``queue_bytes`` (drop-tail).
5. **Corruption** (``corrupt``): one uniformly random bit of the datagram is
   flipped; what is delivered (and any duplicate) carries it.
6. **Delay**: delivered at departure + ``delay_s`` + uniform(-``jitter_s``,
   +``jitter_s``), never before the departure. With ``keep_order`` it is held
   until the last datagram scheduled before it is due, so jitter bunches
   instead of reordering.
7. **Duplication** (``duplicate``): a second, identical copy with its own
   delay draw (step 6); ``duplicated``. Both copies count as ``delivered``.

A probability of 0 or 1 draws nothing, nor does a feature left unset, and a
datagram once lost draws nothing more: the stream of draws is a function of
the configuration, the seed and the calls, so a run repeats exactly. The
counters keep ``sent + duplicated == delivered + pending + all lost``. The
delay percentiles (to ``DELAY_BIN_S``) are of the scheduled delay (due time - send time, so
queueing in the bucket included) of the datagrams delivered so far,
independent of how often the caller polls.
"""

from __future__ import annotations

import heapq
from collections import Counter, deque
from collections.abc import Iterator

import numpy as np
from pydantic import Field

from mavlink_dialect.config_base import Model

DELAY_BIN_S = 1e-4
"""Resolution of the delay percentiles (the maximum is exact)."""
DUE_TOLERANCE_S = 1e-9
"""A datagram due this little after ``now_s`` is delivered at ``now_s``."""

_UNIFORM_BLOCK = 1024
"""Uniforms drawn per call into the generator (~0.5 us a call however many)."""


class BurstConfig(Model):
    """Gilbert-Elliott bursts: a good and a bad state, stepped once per datagram."""

    p_enter: float = Field(ge=0, le=1)
    """Probability per datagram of going from the good state to the bad one."""
    p_exit: float = Field(gt=0, le=1)
    """Probability per datagram of leaving the bad state: a burst lasts 1 / p_exit datagrams
    on average."""
    loss_in_burst: float = Field(default=1.0, ge=0, le=1)
    """Probability that a datagram sent in the bad state is lost."""
    loss_outside: float = Field(default=0.0, ge=0, le=1)
    """Probability that a datagram sent in the good state is lost."""


class ImpairmentConfig(Model):
    """What one direction of one link does to its datagrams (all times in simulation seconds)."""

    loss: float = Field(default=0.0, ge=0, le=1)
    """Probability that a datagram is lost, independently of every other (Bernoulli)."""
    burst: BurstConfig | None = None
    """Bursty loss (Gilbert-Elliott), before the Bernoulli loss; None: no bursts."""
    delay_s: float = Field(default=0.0, ge=0)
    """Delay from leaving the token bucket to delivery, seconds."""
    jitter_s: float = Field(default=0.0, ge=0)
    """Half-width of the uniform jitter added to ``delay_s``, seconds (the sum is kept >= 0)."""
    keep_order: bool = False
    """Never deliver a datagram before one sent earlier: jitter then bunches, never reorders."""
    duplicate: float = Field(default=0.0, ge=0, le=1)
    """Probability that a datagram is delivered twice (the copy has its own delay)."""
    corrupt: float = Field(default=0.0, ge=0, le=1)
    """Probability that one uniformly random bit of a datagram is flipped."""
    rate_bytes_s: float | None = Field(default=None, gt=0)
    """Token bucket rate, bytes per second; None: unlimited."""
    bucket_bytes: int = Field(default=1500, gt=0)
    """Token bucket depth, bytes: the burst that passes at once after a quiet spell."""
    queue_bytes: int = Field(default=65536, gt=0)
    """Bound of the drop-tail queue of datagrams waiting for tokens, bytes."""

    @property
    def ideal(self) -> bool:
        """The link is perfect: every datagram is delivered at once, unchanged, exactly once."""
        burst = self.burst
        no_burst = burst is None or (burst.p_enter == 0 and burst.loss_outside == 0)
        return (
            no_burst
            and self.loss == 0
            and self.delay_s == 0
            and self.jitter_s == 0
            and self.duplicate == 0
            and self.corrupt == 0
            and self.rate_bytes_s is None
        )


def _uniforms(rng: np.random.Generator) -> Iterator[float]:
    while True:
        yield from rng.random(_UNIFORM_BLOCK).tolist()


class LinkImpairment:
    """One direction of one link: ``send`` datagrams, ``deliver`` those that are due."""

    __slots__ = (
        "_bad",
        "_bucket_bytes",
        "_bucket_t",
        "_burst",
        "_corrupt",
        "_corrupted",
        "_delay_bins",
        "_delay_max_s",
        "_delay_s",
        "_delivered",
        "_draw",
        "_duplicate",
        "_duplicated",
        "_heap",
        "_jitter_s",
        "_keep_order",
        "_last_due",
        "_loss",
        "_lost_burst",
        "_lost_outage",
        "_lost_queue",
        "_lost_random",
        "_queue_bytes",
        "_rate",
        "_sent",
        "_seq",
        "_tokens",
        "_waiting",
        "_waiting_bytes",
        "config",
    )

    def __init__(self, config: ImpairmentConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._draw = _uniforms(rng).__next__
        self._burst = config.burst
        self._bad = False
        self._loss = config.loss
        self._rate = config.rate_bytes_s
        self._bucket_bytes = float(config.bucket_bytes)
        self._queue_bytes = config.queue_bytes
        self._tokens = self._bucket_bytes
        self._bucket_t = float("-inf")
        self._waiting: deque[tuple[float, int]] = deque()
        """Departure time and size of each datagram in the bucket's queue, in order."""
        self._waiting_bytes = 0
        self._corrupt = config.corrupt
        self._delay_s = config.delay_s
        self._jitter_s = config.jitter_s
        self._keep_order = config.keep_order
        self._last_due = float("-inf")
        self._duplicate = config.duplicate
        self._heap: list[tuple[float, int, float, bytes]] = []
        """(due time, send order, scheduled delay, datagram)."""
        self._seq = 0
        self._delay_bins: Counter[int] = Counter()
        """Delivered delays in bins of ``DELAY_BIN_S``: bounded memory in a long run."""
        self._delay_max_s = 0.0
        self._sent = 0
        self._delivered = 0
        self._lost_random = 0
        self._lost_burst = 0
        self._lost_queue = 0
        self._lost_outage = 0
        self._duplicated = 0
        self._corrupted = 0

    def _chance(self, p: float) -> bool:
        """True with probability ``p``, drawing only when 0 < p < 1."""
        return p >= 1.0 or (p > 0.0 and self._draw() < p)

    def send(self, data: bytes, now_s: float, *, outage: bool = False) -> None:
        """Decide the fate of ``data``, sent at simulation time ``now_s``."""
        self._sent += 1
        if outage:
            self._lost_outage += 1
            return
        if self._burst is not None and self._burst_loses(self._burst):
            self._lost_burst += 1
            return
        if self._loss and self._chance(self._loss):
            self._lost_random += 1
            return
        departure_s = now_s
        if self._rate is not None:
            queued = self._queue(len(data), now_s, self._rate)
            if queued is None:
                self._lost_queue += 1
                return
            departure_s = queued
        if self._corrupt and data and self._chance(self._corrupt):
            data = self._flip_bit(data)
            self._corrupted += 1
        self._schedule(data, now_s, departure_s)
        if self._duplicate and self._chance(self._duplicate):
            self._duplicated += 1
            self._schedule(data, now_s, departure_s)

    def _burst_loses(self, burst: BurstConfig) -> bool:
        """Step the Gilbert-Elliott chain, then draw the loss of the state it is in."""
        if self._bad:
            self._bad = not self._chance(burst.p_exit)
        else:
            self._bad = self._chance(burst.p_enter)
        return self._chance(burst.loss_in_burst if self._bad else burst.loss_outside)

    def _queue(self, size: int, now_s: float, rate: float) -> float | None:
        """The departure time of a datagram of ``size`` bytes, or None if the queue is full."""
        waiting = self._waiting
        while waiting and waiting[0][0] <= now_s + DUE_TOLERANCE_S:
            self._waiting_bytes -= waiting.popleft()[1]
        start_s = max(now_s, self._bucket_t)
        tokens = min(self._bucket_bytes, self._tokens + (start_s - self._bucket_t) * rate)
        departure_s = start_s if tokens >= size else start_s + (size - tokens) / rate
        if departure_s > now_s + DUE_TOLERANCE_S:
            if self._waiting_bytes + size > self._queue_bytes:
                return None
            waiting.append((departure_s, size))
            self._waiting_bytes += size
        self._tokens = max(tokens - size, 0.0)
        self._bucket_t = departure_s
        return departure_s

    def _flip_bit(self, data: bytes) -> bytes:
        bits = 8 * len(data)
        bit = min(int(self._draw() * bits), bits - 1)
        flipped = bytearray(data)
        flipped[bit >> 3] ^= 1 << (bit & 7)
        return bytes(flipped)

    def _schedule(self, data: bytes, now_s: float, departure_s: float) -> None:
        due_s = departure_s + self._delay_s
        if self._jitter_s:
            due_s = max(departure_s, due_s + self._jitter_s * (2.0 * self._draw() - 1.0))
        if self._keep_order:
            due_s = max(due_s, self._last_due)
            self._last_due = due_s
        heapq.heappush(self._heap, (due_s, self._seq, due_s - now_s, data))
        self._seq += 1

    def deliver(self, now_s: float) -> list[bytes]:
        """Every datagram due at or before ``now_s``, in due-time order (ties in send order)."""
        heap = self._heap
        limit = now_s + DUE_TOLERANCE_S
        out: list[bytes] = []
        if not heap or heap[0][0] > limit:
            return out
        bins = self._delay_bins
        pop = heapq.heappop
        while heap and heap[0][0] <= limit:
            _, _, delay_s, data = pop(heap)
            out.append(data)
            bins[round(delay_s / DELAY_BIN_S)] += 1
            self._delay_max_s = max(self._delay_max_s, delay_s)
        self._delivered += len(out)
        return out

    def next_due_s(self) -> float | None:
        """When the next datagram is due, or None when none is pending."""
        return self._heap[0][0] if self._heap else None

    def pending(self) -> int:
        """Datagrams (and copies) scheduled and not yet delivered."""
        return len(self._heap)

    def counters(self) -> dict[str, object]:
        """What happened so far; ``delay_s`` is over delivered datagrams (None when none)."""
        delay: dict[str, float | None] = {"p50": None, "p99": None, "max": None}
        if self._delay_bins:
            edges = np.array(sorted(self._delay_bins), dtype=np.float64)
            counts = np.array([self._delay_bins[int(b)] for b in edges], dtype=np.float64)
            rank = np.cumsum(counts) / counts.sum()
            p50, p99 = (float(edges[np.searchsorted(rank, q)]) * DELAY_BIN_S for q in (0.5, 0.99))
            delay = {"p50": p50, "p99": p99, "max": self._delay_max_s}
        return {
            "sent": self._sent,
            "delivered": self._delivered,
            "lost_random": self._lost_random,
            "lost_burst": self._lost_burst,
            "lost_queue": self._lost_queue,
            "lost_outage": self._lost_outage,
            "duplicated": self._duplicated,
            "corrupted": self._corrupted,
            "delay_s": delay,
        }
