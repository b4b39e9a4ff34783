"""A mapping session: acquisition thread -> queue -> mapping loop (preprocess, map, centroid) -> Rerun.

Used by `demo`, `live` and `replay`; ends cleanly on --seconds, Ctrl-C, the end of a finite source
or a crash in either thread, and always saves (recording closed, last update, .rrd flushed, export).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import ConfigError, ExperimentConfig
from app.preprocess import SamplePreprocessor
from app.streaming import MapSnapshot, RerunStreamer
from devices.samples import DeviceEvent, SampleBatch
from mapping.grid import GridSpec, ProbabilisticMap
from mapping.sensor_models import make_model

log = logging.getLogger(__name__)

#: How often the loop drains the queue (wall s): finger samples reach the viewer this quickly.
DRAIN_S = 0.05
#: Longest centroid history kept (updates); older entries are dropped so memory stays bounded.
HISTORY_MAX = 100_000
#: Most interval boundaries run at once after a jump of the device clock (see _run_due_updates).
MAX_CATCH_UP = 1000
#: Angular resolution of the streamed shell mesh (the export keeps mapping.spherical's defaults).
SHELL_N_THETA = 24
SHELL_N_PHI = 48
#: Batches the acquisition queue holds before the producer has to drop (it reports queue_full).
QUEUE_MAX = 10_000


@dataclass(frozen=True)
class Progress:
    """What the one-line progress display shows."""

    elapsed_s: float  # wall seconds since start
    sensor_s: float  # newest device time
    samples: int  # finger samples received
    samples_per_s: float  # over the last display period, wall clock
    occupied: int
    queue_depth: int
    updates: int


@dataclass
class SessionResult:
    """The summary a command prints at the end of a session."""

    samples_received: int = 0  # every sample drained from the queue (all stations)
    finger_samples: int = 0
    samples_used: int = 0  # inserted in the map (inside the workspace)
    samples_outside: int = 0
    samples_nonfinite: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    updates: int = 0
    occupied_count: int = 0
    centroid_ws_cm: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    sensor_s: float = 0.0
    wall_s: float = 0.0
    events: dict[str, int] = field(default_factory=dict)
    identity: str = ""
    interrupted: bool = False
    ended_by: str = ""  # "seconds", "end of source", "ctrl-c", "error"
    error: BaseException | None = None
    export_path: Path | None = None
    session_dir: Path | None = None


class Session:
    """One session over a source; `run()` blocks until it ends and returns a `SessionResult`.

    source_factory: makes a fresh source (driver, replay...) honouring the source read contract.
    streamer: where the state goes (a disabled streamer logs nothing).
    recorder: an acquisition listener (devices.recording.SessionRecorder) closed at the end, or None.
    seconds: stop once the device clock reaches this many seconds (None: until the source ends or
        Ctrl-C). Samples at or after it are left out of the map and of the listeners (the recorded
        samples.csv), so the session is exactly that long and its replay maps the same samples;
        raw.bin (written by the driver) keeps every byte.
    interval_s: map update period on the device clock (cfg.interval_s by default). Update k holds
        the samples with t_s < k * interval, so a replay gives the same updates as the live session;
        the final map never depends on it (exact fixed-point log-odds).
    export: path of the .npz written at the end (or None).
    progress: called about twice a second with a `Progress`, from the calling thread.
    shell: stream the spherical shell mesh (`object/shell`), recomputed when `shell_period_s` of
        device time has passed since the last one, and at the final update (it costs ~40 ms and
        ~40 kB per mesh, so not on every update of a fast interval).
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        source_factory: Callable[[], Any],
        streamer: RerunStreamer,
        *,
        recorder: Any | None = None,
        listeners: Sequence[Any] = (),
        seconds: float | None = None,
        interval_s: float | None = None,
        export: str | Path | None = None,
        progress: Callable[[Progress], None] | None = None,
        progress_period_s: float = 0.5,
        shell: bool = True,
        shell_period_s: float = 5.0,
        reconnect: bool = True,
        stop_event: threading.Event | None = None,
    ) -> None:
        self.cfg = cfg
        self.source_factory = source_factory
        self.streamer = streamer
        self.recorder = recorder
        self.seconds = None if seconds is None else float(seconds)
        listeners = tuple(listeners) + ((recorder,) if recorder is not None else ())
        if self.seconds is not None:
            # the recording ends where the session does, so its replay maps the same samples
            listeners = tuple(_Until(x, self.seconds) for x in listeners)
        self.listeners = listeners
        self.interval_s = float(interval_s if interval_s is not None else cfg.interval_s)
        if not (self.interval_s > 0 and math.isfinite(self.interval_s)):
            raise ConfigError(f"interval is {self.interval_s}, expected a positive number of seconds")
        self.export = None if export is None else Path(export)
        self.progress = progress
        self.progress_period_s = float(progress_period_s)
        self.shell = shell
        self.shell_period_s = float(shell_period_s)
        self._last_shell_t = -math.inf
        self.reconnect = reconnect
        self.stop_event = stop_event or threading.Event()
        self.spec = GridSpec(tuple(cfg.origin_cm), cfg.side_cm, cfg.cell_cm)  # type: ignore[arg-type]
        self.map = ProbabilisticMap(self.spec, make_model(cfg.sensor_model, cfg.sigma_cm, cfg.p_hit),
                                    cfg.threshold)
        self.pre = SamplePreprocessor(cfg)
        #: (update, t_s, centroid_ws_cm (3,)) per update, bounded.
        self.centroid_history: deque[tuple[int, float, np.ndarray]] = deque(maxlen=HISTORY_MAX)
        self.queue: queue.Queue[Any] = queue.Queue(maxsize=QUEUE_MAX)
        self.result = SessionResult()
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []  # (t_s, xyz) waiting for an update
        self._k = 1  # index of the next interval boundary, at k * interval_s
        self._t_last = 0.0  # newest device time taken into the session
        self._t_seen = 0.0  # newest device time received (may pass --seconds)
        self._acq: Any = None

    # ------------------------------------------------------------------ main loop
    def run(self) -> SessionResult:
        """Acquire, map and stream until the session ends; always finalises (see module doc)."""
        from devices.acquisition import AcquisitionThread

        res = self.result
        t0 = time.monotonic()
        self.streamer.log_static()
        self.streamer.log_text("session", "session started", 0.0)
        acq = AcquisitionThread(self.source_factory, self.queue, listeners=self.listeners,
                                reconnect=self.reconnect)
        self._acq = acq
        last_progress = t0
        last_samples = 0
        try:
            acq.start()
            while True:
                self._drain(block_s=DRAIN_S)
                self._run_due_updates()
                acq.check()  # re-raises an exception of the acquisition thread
                if self.seconds is not None and self._t_seen >= self.seconds:
                    res.ended_by = "seconds"
                    break
                if self._source_ended(acq):
                    res.ended_by = "end of source"
                    break
                if self.stop_event.is_set():
                    res.ended_by = "stopped"
                    break
                now = time.monotonic()
                if self.progress is not None and now - last_progress >= self.progress_period_s:
                    rate = (res.finger_samples - last_samples) / (now - last_progress)
                    last_progress, last_samples = now, res.finger_samples
                    self.progress(self._progress(now - t0, rate))
        except KeyboardInterrupt:
            res.interrupted = True
            res.ended_by = "ctrl-c"
        except Exception as err:
            res.error = err
            res.ended_by = "error"
            log.debug("session ended by an error", exc_info=True)
        finally:
            self._finish(acq, t0)
        return res

    def _source_ended(self, acq: Any) -> bool:
        """A finite source is exhausted and everything it produced has been drained."""
        return bool(acq.done.is_set() and self.queue.empty())

    # ------------------------------------------------------------------ steps
    def _drain(self, block_s: float) -> None:
        """Take everything on the queue (waiting up to `block_s` for the first item)."""
        items: list[Any] = []
        try:
            items.append(self.queue.get(timeout=block_s) if block_s > 0 else self.queue.get_nowait())
            while True:
                items.append(self.queue.get_nowait())
        except queue.Empty:
            pass
        for item in items:
            if isinstance(item, SampleBatch):
                self._take_batch(item)
            elif isinstance(item, DeviceEvent):
                self._take_event(item)
            else:
                log.warning("ignoring %r on the acquisition queue", type(item).__name__)

    def _take_batch(self, batch: SampleBatch) -> None:
        res = self.result
        if not len(batch):
            return
        self._t_seen = max(self._t_seen, float(np.max(batch.t_s)))
        if self.seconds is not None:
            batch = batch.select(batch.t_s < self.seconds)
            if not len(batch):
                return
        res.samples_received += len(batch)
        self._t_last = max(self._t_last, float(np.max(batch.t_s)))
        prep = self.pre.process(batch)
        res.finger_samples += len(prep.fingers)
        for k, v in prep.dropped.items():
            res.dropped[k] = res.dropped.get(k, 0) + int(v)
        self.streamer.log_samples(prep.fingers)
        if len(prep.map_t_s):
            self._pending.append((np.asarray(prep.map_t_s, dtype=np.float64),
                                  np.asarray(prep.map_xyz_cm, dtype=np.float64)))

    def _take_event(self, event: DeviceEvent) -> None:
        res = self.result
        res.events[event.kind] = res.events.get(event.kind, 0) + 1
        if event.kind == "identity":
            res.identity = event.message
            if self.recorder is not None and hasattr(self.recorder, "identity"):
                self.recorder.identity = event.message  # written to session.toml at close
        self.streamer.log_event(event, self._t_last)

    def _run_due_updates(self) -> None:
        """One update per interval boundary the device clock has passed (samples split at it).

        A run of more than MAX_CATCH_UP empty intervals before the oldest pending sample (a device
        clock jump, a corrupt timestamp) is skipped instead of streaming thousands of identical
        updates. The decision depends on the sample times only, so live and replay agree.
        """
        while self._t_last >= self._k * self.interval_s:
            if self._pending:
                k_first = math.floor(float(self._pending[0][0].min()) / self.interval_s) + 1
                if k_first - self._k > MAX_CATCH_UP:
                    log.warning("device clock jumped to %.1f s: skipping %d empty update intervals",
                                k_first * self.interval_s, k_first - self._k)
                    self._k = k_first
            boundary = self._k * self.interval_s
            self._update(before_s=boundary, t_s=boundary)
            self._k += 1

    def _update(self, before_s: float | None, t_s: float, final: bool = False) -> None:
        """Insert pending samples with t < before_s (all when None), then stream the state."""
        take: list[np.ndarray] = []
        keep: list[tuple[np.ndarray, np.ndarray]] = []
        for t, xyz in self._pending:
            if before_s is None:
                take.append(xyz)
                continue
            m = t < before_s
            if m.all():
                take.append(xyz)
            elif m.any():
                take.append(xyz[m])
                keep.append((t[~m], xyz[~m]))
            else:
                keep.append((t, xyz))
        self._pending = keep
        if take:
            self.map.update(np.concatenate(take))
        res = self.result
        res.updates += 1
        centroid = self.map.centroid_ws_cm()
        self.centroid_history.append((res.updates, float(t_s), centroid))
        verts = tris = None
        due = final or t_s - self._last_shell_t >= self.shell_period_s - 1e-9
        if self.shell and due and self.streamer.enabled and np.all(np.isfinite(centroid)):
            verts, tris = self._shell(centroid)
            self._last_shell_t = t_s
        self.streamer.log_update(MapSnapshot(
            update=res.updates, t_s=float(t_s),
            occupied_ws_cm=self.map.occupied_centres_ws_cm(),
            occupied_probability=self.map.occupied_probability(),
            centroid_ws_cm=centroid, samples_total=int(self.map.samples_used),
            samples_received=res.finger_samples,
            shell_vertices_cm=verts, shell_triangles=tris,
        ))

    def _shell(self, centroid_ws_cm: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The spherical shell mesh (object frame cm) of the current map, or (None, None)."""
        try:
            from mapping import spherical
        except ImportError:  # pragma: no cover - mapping.spherical not built yet
            return None, None
        radius, theta, phi = spherical.shell_radius(self.map.probability(), self.spec,
                                                    centroid_ws_cm, threshold=self.cfg.threshold,
                                                    n_theta=SHELL_N_THETA, n_phi=SHELL_N_PHI)
        verts, tris = spherical.shell_mesh(radius, theta, phi)
        return verts, tris

    def _progress(self, elapsed_s: float, rate: float) -> Progress:
        return Progress(elapsed_s=elapsed_s, sensor_s=self._t_last,
                        samples=self.result.finger_samples, samples_per_s=rate,
                        occupied=self.map.occupied_count, queue_depth=self.queue.qsize(),
                        updates=self.result.updates)

    # ------------------------------------------------------------------ the end
    def _finish(self, acq: Any, t0: float) -> None:
        """Stop acquisition, map what is left, close recording, stream and export (in that order)."""
        res = self.result
        steps: list[tuple[str, Callable[[], None]]] = [
            ("stopping acquisition", lambda: acq.stop(5.0)),
            ("draining the queue", self._drain_rest),
            ("closing the recording", self._close_recorder),
            ("the last map update", self._final_update),
            ("exporting", self._export),
            ("closing the Rerun stream", self._close_streamer),
        ]
        for what, step in steps:
            try:
                step()
            except KeyboardInterrupt:
                res.interrupted = True
            except Exception as err:
                log.error("while %s: %s", what, err)
                if res.error is None:
                    res.error = err
                    res.ended_by = res.ended_by or "error"
        if res.error is None and acq is not None and getattr(acq, "error", None) is not None:
            res.error = acq.error
            res.ended_by = "error"
        res.samples_used = int(self.map.samples_used)
        res.samples_outside = int(self.map.samples_outside)
        res.samples_nonfinite = int(self.map.samples_nonfinite)
        res.occupied_count = int(self.map.occupied_count)
        res.centroid_ws_cm = self.map.centroid_ws_cm()
        res.sensor_s = self._t_last
        res.wall_s = time.monotonic() - t0
        res.export_path = self.export
        if self.recorder is not None:
            res.session_dir = Path(self.recorder.directory)

    def _drain_rest(self) -> None:
        self._drain(block_s=0.0)
        if self._acq is not None:
            for item in self._acq.undelivered():
                self.queue.put(item)
                self._drain(block_s=0.0)

    def _close_recorder(self) -> None:
        if self.recorder is not None:
            self.recorder.close()

    def _final_update(self) -> None:
        # every sample left (including those past the last boundary) goes into the final update
        self._update(before_s=None, t_s=self._t_last, final=True)
        res = self.result
        why = res.ended_by or "end"
        msg = f"session ended ({why}): {self.map.occupied_count} occupied cells"
        if res.error is not None:
            msg += f"; error: {res.error}"
        self.streamer.log_text("session", msg, self._t_last)

    def _export(self) -> None:
        if self.export is None:
            return
        from app.export import export_npz

        export_npz(self.export, self.map, centroid_history=self.centroid_history,
                   threshold=self.cfg.threshold)

    def _close_streamer(self) -> None:
        self.streamer.close()


class _Until:
    """Wraps an acquisition listener so it sees only samples with t_s < `seconds` (events as is)."""

    def __init__(self, inner: Any, seconds: float) -> None:
        self.inner = inner
        self.seconds = float(seconds)

    def on_batch(self, batch: SampleBatch) -> None:
        """Forward the part of `batch` before the end of the session."""
        keep = batch.t_s < self.seconds
        if keep.all():
            self.inner.on_batch(batch)
        elif keep.any():
            self.inner.on_batch(batch.select(keep))

    def __getattr__(self, name: str) -> Any:
        # on_event, tick, on_raw... go straight through (AcquisitionThread looks them up by name)
        return getattr(self.inner, name)
