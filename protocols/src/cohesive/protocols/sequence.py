"""Publishers whose lost samples a subscriber gets back: zenoh.ext's advanced pub/sub.

Every robot and twin publisher is an advanced publisher: Zenoh numbers its samples (the
sample's source info), it keeps the last ones in a cache, sends a heartbeat with its last
number, and announces itself with a liveliness token. An advanced subscriber (the recorder)
then notices what it missed, the last sample included, and queries it back from the cache;
what the cache no longer holds is reported as a miss, which ``MissCounter`` counts per key.
Both ends need sessions with timestamping on (``session.session_config`` sets it for every
process). The payload stays the message alone.
"""

from __future__ import annotations

from collections.abc import Callable

import zenoh
import zenoh.ext

CACHE_SAMPLES = 100
"""Samples a publisher keeps per key: 3 s at 33 Hz, which covers a link outage (up to the 1 s
lease) plus the reconnect."""
SNAPSHOT_CACHE_SAMPLES = 33
"""Snapshots the twin keeps: 1 s at 33 Hz. A snapshot of 1000 robots is ~48 kB, so even this
cache holds ~1.6 MB."""
HEARTBEAT = 1.0
"""Period of a publisher's heartbeat [s]: its last number, so that a subscriber notices a lost
last sample within a second."""
HISTORY_AGE = 10.0
"""Oldest sample [s] a subscriber fetches from a publisher it discovers (at its own start, or a
publisher back from an outage, whose lost samples come back this way). Well beyond the states'
cache (3 s), because a reconnect on a loaded machine took over 2 s and an age of 3 s then
dropped the oldest lost sample; it keeps a subscriber started mid-trial from pulling the last
100 s of a 1 Hz key such as health."""

SourceId = tuple[str, int]
"""A publisher's global id: (Zenoh session id, entity id)."""


class SequencedPublisher:
    """An advanced publisher (cache, heartbeat, liveliness token). Call it from one thread."""

    def __init__(self, publisher: zenoh.ext.AdvancedPublisher) -> None:
        self._publisher = publisher

    def put(self, payload: bytes) -> None:
        """Put ``payload``; Zenoh numbers and caches it."""
        self._publisher.put(payload)

    def undeclare(self) -> None:
        """Undeclare the publisher, its heartbeat and its token (explicitly: see the notes)."""
        self._publisher.undeclare()  # type: ignore[no-untyped-call]


def declare_sequenced_publisher(
    session: zenoh.Session,
    key: str,
    congestion_control: zenoh.CongestionControl,
    cache: int = CACHE_SAMPLES,
) -> SequencedPublisher:
    """An advanced publisher on ``key`` keeping the last ``cache`` samples."""
    return SequencedPublisher(
        zenoh.ext.declare_advanced_publisher(
            session,
            key,
            congestion_control=congestion_control,
            cache=zenoh.ext.CacheConfig(cache),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(
                heartbeat=HEARTBEAT, sporadic_heartbeat=None
            ),
            publisher_detection=True,
        )
    )


def declare_recovering_subscriber(
    session: zenoh.Session, key: str, on_sample: Callable[[zenoh.Sample], None]
) -> zenoh.ext.AdvancedSubscriber[None]:
    """An advanced subscriber on ``key`` that recovers missed samples from the publishers'
    caches (on each heartbeat or later sample) and fetches the last ``HISTORY_AGE`` s of each
    publisher it discovers. Recovered samples reach ``on_sample`` late, on a Zenoh thread."""
    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        on_sample,
        history=zenoh.ext.HistoryConfig(
            detect_late_publishers=True, max_samples=CACHE_SAMPLES, max_age=HISTORY_AGE
        ),
        recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True,
    )


def source_of(global_id: zenoh.EntityGlobalId) -> SourceId:
    """The hashable form of a publisher's global id."""
    return str(global_id.zid), int(global_id.eid)


class MissCounter:
    """Samples never received and no longer in a publisher's cache, per key.

    Feed it every sample (to learn each publisher's key) and every ``zenoh.ext.Miss``, from one
    thread. A miss from a publisher none of whose samples arrived is counted under its id.
    """

    def __init__(self) -> None:
        self._keys: dict[SourceId, str] = {}
        self.lost: dict[str, int] = {}
        """Key → samples missed for good."""

    def saw(self, sample: zenoh.Sample) -> None:
        """Note the key of ``sample``'s publisher."""
        info = sample.source_info
        if info is not None:
            self._keys[source_of(info.source_id)] = str(sample.key_expr)

    def missed(self, miss: zenoh.ext.Miss) -> None:
        """Count ``miss`` under its publisher's key."""
        source = source_of(miss.source)
        key = self._keys.get(source, f"{source[0]}/{source[1]}")
        self.lost[key] = self.lost.get(key, 0) + miss.nb

    @property
    def total(self) -> int:
        """Samples missed for good on every key."""
        return sum(self.lost.values())
