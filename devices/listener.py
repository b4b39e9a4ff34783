"""The acquisition listener: what the acquisition thread calls for every batch and event.

A base class with harmless defaults (python-can's `Listener`): a listener overrides what it needs,
and the thread calls every method directly, with no probing for which ones exist.
"""

from __future__ import annotations

from devices.samples import DeviceEvent, SampleBatch


class Listener:
    """Sees every batch and event on the acquisition thread, before the queue to the mapping side.

    So a stalled consumer never costs a listener (the recorder) a sample. Methods run on the
    acquisition thread and must be quick; an exception from `on_batch` or `on_event` ends the
    acquisition (it is re-raised in the consumer).
    """

    def on_batch(self, batch: SampleBatch) -> None:
        """A batch of samples, session time (device clock, continuous across reconnections)."""

    def on_event(self, event: DeviceEvent) -> None:
        """A device or acquisition event (connected, frame_gap, link_lost, overrun, ...)."""

    def tick(self) -> None:
        """Called on every turn of the acquisition loop (periodic work such as an fsync)."""

    def stop(self) -> None:
        """The session is over: release resources (called once, by the session, after acquisition)."""
