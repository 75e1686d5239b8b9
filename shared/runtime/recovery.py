"""No decision lost across a partition: decisions are published with a bounded cache that a
recorder recovers missed samples from after the link heals (``zenoh.ext`` advanced
publisher and subscriber).

- :func:`cached_publisher`: an advanced publisher keeping the last ``cache_samples`` samples
  of its key, announcing itself (publisher detection) and sending a heartbeat with its last
  sequence number every :data:`HEARTBEAT_S` s (miss detection).
- :func:`recovering_subscriber`: an advanced subscriber that detects publishers (also late
  ones), gets their history, follows their heartbeats and queries the publisher's cache for
  every sample it missed; what is past the cache is reported to ``on_miss(n)``.

The bound: a publisher keeps ``cache_samples`` samples per key (stage 1's default
:data:`DEFAULT_DECISION_CACHE` = 600 decisions = 60 s at 10 decisions/s). A partition
longer than that loses the oldest decisions of it, and the recorder counts them
(``lost_decisions``); recovered ones are counted too (``recovered_decisions``).

Zenoh's advanced publisher and subscriber talk on ``<key>/@adv/...`` (a verbatim ``@adv``
chunk that ``**`` does not match); the secure profile's access control names those keys
(:mod:`hexfault.runtime.acl`).
"""

from __future__ import annotations

import collections
import statistics
from collections.abc import Callable

import zenoh
import zenoh.ext as ze

HEARTBEAT_S = 0.5
DEFAULT_DECISION_CACHE = 600
ADV = "@adv"


def cached_publisher(session: zenoh.Session, key: str, cache_samples: int,
                     encoding: zenoh.Encoding, congestion_control: zenoh.CongestionControl
                     ) -> object:
    """A publisher of ``key`` with a cache of ``cache_samples`` samples (0: a plain one)."""
    if cache_samples <= 0:
        return session.declare_publisher(key, encoding=encoding,
                                         congestion_control=congestion_control)
    return ze.declare_advanced_publisher(
        session, key, encoding=encoding, congestion_control=congestion_control,
        cache=ze.CacheConfig(max_samples=int(cache_samples)),
        sample_miss_detection=ze.MissDetectionConfig(heartbeat=HEARTBEAT_S,
                                                     sporadic_heartbeat=None),
        publisher_detection=True,
    )


def recovering_subscriber(session: zenoh.Session, key: str,
                          on_sample: Callable[[zenoh.Sample], None],
                          on_miss: Callable[[int], None], history_samples: int
                          ) -> tuple[object, object]:
    """An advanced subscriber of ``key`` recovering missed samples, and its miss listener
    (undeclare both). ``history_samples``: how many samples per publisher to fetch when it is
    (re)discovered."""
    sub = ze.declare_advanced_subscriber(
        session, key, on_sample,
        history=ze.HistoryConfig(detect_late_publishers=True, max_samples=int(history_samples)),
        recovery=ze.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True,
    )
    listener = sub.sample_miss_listener(lambda miss: on_miss(int(miss.nb)))
    return sub, listener


#: Inter-sample intervals :class:`StreamGaps` keeps per stream to estimate the period.
GAP_WINDOW = 32


class StreamGaps:
    """Counts samples missing from regular streams (one per robot), by the samples' own time.

    A hexfault router drops, for one consumer alone, what that consumer's queue cannot take
    (:data:`hexfault.runtime.zconf.ROUTER_EGRESS_QOS`); the consumer sees that as a hole in
    a stream that is otherwise regular (feature vectors every 1/``--features-rate`` s of
    sample time). :meth:`observe` returns how many samples the hole held: the time since the
    previous sample divided by the stream's period (the median of the last
    :data:`GAP_WINDOW` intervals), rounded, minus one. A time that does not advance (a
    restarted source, a replay) starts the stream again and counts nothing. A hole also
    counts what was never made (a telemetry outage at the featurizer): the counter says
    "missing", the featurizer's own counters say why.
    """

    def __init__(self) -> None:
        self._last: dict[str, float] = {}
        self._dts: dict[str, collections.deque[float]] = {}

    def observe(self, stream: str, t: float) -> int:
        """Record sample time ``t`` (s) of ``stream``; the number of samples missing before it."""
        last = self._last.get(stream)
        self._last[stream] = t
        if last is None:
            return 0
        dt = t - last
        if not dt > 0:  # also NaN
            self._dts.pop(stream, None)
            return 0
        dts = self._dts.setdefault(stream, collections.deque(maxlen=GAP_WINDOW))
        missing = 0
        if len(dts) >= 4:
            period = statistics.median(dts)
            missing = max(0, round(dt / period) - 1)
        if missing == 0:
            dts.append(dt)  # a hole is not a period
        return missing
