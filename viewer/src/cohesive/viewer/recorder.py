"""The recorder: every sample of a fleet, from Zenoh into a Recording. It only subscribes.

Threading: the Zenoh callback stamps the receipt time and queues the sample, nothing more, so
delivery is never held up by the disk (a slow callback delays every key; see the Zenoh notes).
The queue is unbounded: nothing is dropped, and memory grows while the disk lags. One writer
thread owns the Recording; it closes a chunk at least every ``CHUNK_SECONDS`` and hands each
batch to the operating system, so a recorder killed outright loses at most its last chunk.

One trial per recording: once a later trial begins on the fleet (``fleet.starts_trial`` of the
twin's statuses, or the twin's snapshot steps going back), nothing more is written and
``on_next_trial`` is called, so the file never holds two trials.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh
import zenoh.ext

from cohesive.protocols import keys
from cohesive.protocols.messages import MessageError, Snapshot, TwinStatus, decode
from cohesive.protocols.scenario import Scenario
from cohesive.protocols.sequence import MissCounter, declare_recovering_subscriber
from cohesive.protocols.snapshots import Array, snapshot_arrays
from cohesive.viewer import foxglove_scene
from cohesive.viewer.fleet import starts_trial
from cohesive.viewer.recording import Recording

CHUNK_SECONDS = 1.0
"""Longest time a message waits in an open chunk [s]: what a kill -9 can lose at low rates."""
DRAIN_QUIET = 0.2
"""Seconds with no sample after which ``stop`` unsubscribes: the samples still on their way
when it was called (a trial's last states, behind a stalled router or process) are written."""
DRAIN_LIMIT = 1.0
"""Longest ``stop`` waits for that quiet [s]: a fleet still running is never quiet."""


class Recorder:
    """Writes every sample on ``cohesive/<fleet>/**`` to ``recording`` between start and stop.

    log time = receipt [ns, time.time_ns]; publish time = the sample's Zenoh timestamp (routers
    stamp what they route) or, without one, the log time. The subscription recovers samples
    the network lost from the publishers' caches (``cohesive.protocols.sequence``): those
    arrive late, so their log time is well after their publish time, and they may be written
    after newer samples of their key. It also fetches the last ``HISTORY_AGE`` s of each
    publisher it discovers, so a recording started mid-trial begins with up to 3 s of each
    33 Hz key's past (publish time before the start). Samples missed for good are counted in
    ``gaps`` and written to the recording's "gaps" metadata (key → count) when it stops.

    Every sample is written as received, malformed or not: the file holds what the network
    carried, and its readers (report, replay) drop what they cannot use and count it. Snapshots
    are validated too (``messages.decode``, then ``snapshot_arrays`` against the scenario's
    robots when there is one): a malformed one is still written, is counted in ``malformed``,
    and never becomes a scene. With ``scenario``, valid snapshots also become a
    ``foxglove.SceneUpdate`` channel at about 10 Hz (Foxglove's 3D panel). ``on_failure`` is
    called from the writer thread if writing fails; ``stop`` then raises that error.

    A twin status or snapshot that begins a later trial than the recorded one is not written,
    nor is anything after it (counted in ``next_trial``), and ``on_next_trial`` is called from
    the writer thread. Only a sample newer (publish time) than the last of its key that was
    judged can begin one: a sample recovered late from a publisher's cache never does.
    """

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        recording: Recording,
        on_failure: Callable[[], None] = lambda: None,
        scenario: Scenario | None = None,
        on_next_trial: Callable[[], None] = lambda: None,
    ) -> None:
        self.session = session
        self.key = keys.whole_fleet(fleet)
        self._snapshot_key = keys.twin(fleet, "snapshot")
        self._status_key = keys.twin(fleet, "status")
        self._on_next_trial = on_next_trial
        self._status: TwinStatus | None = None
        self._step: int | None = None
        self._judged: dict[str, int] = {}
        """Publish time [ns] of the last status and snapshot judged for a new trial."""
        self.next_trial = 0
        """Samples received once a later trial began, not written (0: none began)."""
        self._scenario = scenario
        self._scene_channel: int | None = None
        self._next_scene = -float("inf")
        """Trial time [s] from which the next snapshot becomes a scene."""
        self.recording = recording
        self.received = 0
        """Samples Zenoh delivered (counted by the writer thread as it takes them)."""
        self.written = 0
        """Samples written to the recording."""
        self.gaps = MissCounter()
        """Messages the publishers sent and the recorder never received, per key."""
        self.malformed = 0
        """Snapshots written that are not valid (counted by the writer thread)."""
        self._on_failure = on_failure
        self._inbox: queue.SimpleQueue[tuple[int, zenoh.Sample | zenoh.ext.Miss] | None] = (
            queue.SimpleQueue()
        )
        """(receipt time [ns], sample or miss report) pairs; None marks the end."""
        self._heard = -float("inf")
        """When the last sample was queued [s, monotonic clock]."""
        self._subscriber: zenoh.ext.AdvancedSubscriber[None] | None = None
        self._misses: zenoh.ext.SampleMissListener[None] | None = None
        self._error: Exception | None = None
        self._thread = threading.Thread(target=self._write_all, name="recorder", daemon=True)

    def start(self) -> None:
        """Start the writer thread and subscribe."""
        self._thread.start()
        inbox = self._inbox

        def enqueue(item: zenoh.Sample | zenoh.ext.Miss) -> None:
            inbox.put((time.time_ns(), item))
            self._heard = time.monotonic()

        self._subscriber = declare_recovering_subscriber(self.session, self.key, enqueue)
        self._misses = self._subscriber.sample_miss_listener(enqueue)

    @property
    def backlog(self) -> int:
        """Samples received and not yet written."""
        return self._inbox.qsize()

    def stop(self) -> None:
        """Once no sample came for DRAIN_QUIET since the call or the last sample (DRAIN_LIMIT at
        most), unsubscribe, write everything queued, and raise the writer's error if it had
        one."""
        asked = time.monotonic()
        deadline = asked + DRAIN_LIMIT
        while (now := time.monotonic()) < deadline and now - max(asked, self._heard) < DRAIN_QUIET:
            time.sleep(DRAIN_QUIET / 4)  # bounded by DRAIN_LIMIT
        if self._misses is not None:
            self._misses.undeclare()  # type: ignore[no-untyped-call]
            self._misses = None
        if self._subscriber is not None:
            self._subscriber.undeclare()  # type: ignore[no-untyped-call]
            self._subscriber = None
        self._inbox.put(None)  # the end mark: the writer stops there
        self._thread.join()
        if self._error is not None:
            self.received += self._inbox.qsize() - 1  # what a failed writer left, less the mark
            raise self._error
        self.recording.add_metadata("gaps", {k: str(n) for k, n in self.gaps.lost.items()})

    def _write_all(self) -> None:
        try:
            self._write_until_stop()
        except Exception as exc:  # handed to the thread that calls stop()
            self._error = exc
            self._on_failure()

    def _write_until_stop(self) -> None:
        close_at = time.monotonic() + CHUNK_SECONDS
        while self._write_batch(max(close_at - time.monotonic(), 0.0)):
            if time.monotonic() >= close_at:
                self.recording.close_chunk()
                close_at = time.monotonic() + CHUNK_SECONDS
            else:
                self.recording.sync()

    def _write_batch(self, timeout: float) -> bool:
        """Write what is queued, waiting up to ``timeout`` s for the first; False at the end."""
        inbox = self._inbox
        try:
            item = inbox.get(timeout=timeout)
            while item is not None:
                self._write(*item)
                item = inbox.get_nowait()
        except queue.Empty:
            return True
        return False

    def _write(self, log_time: int, sample: zenoh.Sample | zenoh.ext.Miss) -> None:
        if isinstance(sample, zenoh.ext.Miss):
            self.gaps.missed(sample)
            return
        self.received += 1
        if self.next_trial:
            self.next_trial += 1
            return
        self.gaps.saw(sample)
        stamp = sample.timestamp
        publish_time = log_time if stamp is None else stamp.get_time_as_ntp64().as_nanos()
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if self._begins_next_trial(key, payload, publish_time):
            self.next_trial = 1
            self._on_next_trial()
            return
        self.recording.write(key, payload, log_time, publish_time)
        self.written += 1
        if key == self._snapshot_key:
            self._check_snapshot(payload, log_time, publish_time)

    def _begins_next_trial(self, key: str, payload: bytes, publish_time: int) -> bool:
        """Whether this sample, a twin status or snapshot newer than the last judged, begins a
        later trial than the one recorded so far."""
        if key not in (self._status_key, self._snapshot_key):
            return False
        if publish_time <= self._judged.get(key, -1):
            return False
        try:
            if key == self._status_key:
                status = decode(payload, TwinStatus)
                previous, self._status = self._status, status
                later = previous is not None and starts_trial(previous, status)
            else:
                step = decode(payload, Snapshot).step
                later = self._step is not None and step < self._step
                self._step = step
        except MessageError:
            return False
        self._judged[key] = publish_time
        return later

    def _check_snapshot(self, payload: bytes, log_time: int, publish_time: int) -> None:
        """Count a malformed snapshot; with a scenario, make a valid one a scene."""
        scenario = self._scenario
        try:
            snapshot = decode(payload, Snapshot)
            arrays = snapshot_arrays(snapshot, len(scenario.robots) if scenario else None)
        except MessageError:
            self.malformed += 1
            return
        if scenario is not None:
            self._write_scene(scenario, snapshot, arrays.positions, log_time, publish_time)

    def _write_scene(
        self,
        scenario: Scenario,
        snapshot: Snapshot,
        positions: Array,
        log_time: int,
        publish_time: int,
    ) -> None:
        """Every PERIOD of trial time, the snapshot as a Foxglove scene."""
        if snapshot.time + 1e-9 < self._next_scene:
            return
        self._next_scene = max(self._next_scene + foxglove_scene.PERIOD, snapshot.time)
        if self._scene_channel is None:
            self._scene_channel = self.recording.add_json_channel(
                foxglove_scene.TOPIC, foxglove_scene.SCHEMA_NAME, foxglove_scene.schema()
            )
        scene = foxglove_scene.scene_update(
            scenario, positions, np.array(snapshot.source), publish_time
        )
        self.recording.write_to(self._scene_channel, scene, log_time, publish_time)
