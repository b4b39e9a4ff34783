"""A mapping session: acquisition thread -> queue -> mapping loop (preprocess, map, centroid) -> Rerun.

Used by `demo`, `live` and `replay`; ends cleanly on --seconds, Ctrl-C, the end of a finite source
or a crash in either thread, and always saves (recording closed, last update, .rrd flushed, export).
"""

from __future__ import annotations

import importlib
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.config import ConfigError, ExperimentConfig
from app.interrupts import InterruptShield
from app.preprocess import Prepared, SamplePreprocessor
from app.streaming import MapSnapshot, RerunStreamer
from devices.samples import DeviceEvent, SampleBatch
from mapping.grid import ProbabilisticMap, UpdateStats
from mapping.sensor_models import make_model

if TYPE_CHECKING:
    from mapping.fusion import FusedMap
    from mapping.shape import ShapeReport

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
#: Intermediate shape measurements take at most this fraction of the mapping loop's wall time
#: (`mapping.shape.measure` costs 0.3 s on a paper-model map, ~1 s on a dense decay map).
SHAPE_MAX_LOAD = 0.05
#: Most object poses streamed per device second (`world/object_pose` is for the eye; at 240 Hz every
#: pose would cost about as much file as the finger samples).
POSE_STREAM_HZ = 30.0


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
    note: str = ""  # what is wrong right now (a stalled unit, a lost link), "" when all is well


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
    shape: ShapeReport | None = None  # mapping.shape.measure of the final map (workspace frame)
    sources: dict[str, int] = field(default_factory=dict)  # occupied cells per fusion source
    interrupts_during_finish: int = 0  # Ctrl-C / SIGTERM counted (not raised) while finishing
    recorded_rows: int | None = None  # rows the recorder wrote to samples.csv (None: no recorder)
    # how far the mapping loop fell behind the samples: at each update, host seconds since the
    # newest sample drained so far arrived (a loop that keeps up stays well under an interval)
    lag_s_max: float = 0.0
    update_s_max: float = 0.0  # the longest map update with its streaming, wall seconds


class Session:
    """One session over a source; `run()` blocks until it ends and returns a `SessionResult`.

    source_factory: makes a fresh source (driver, replay...) honouring the source read contract.
    streamer: where the state goes (a disabled streamer logs nothing).
    recorder: an acquisition listener (devices.io.recorder.SessionRecorder) closed at the end, or None.
    seconds: stop once the device clock reaches this many seconds (None: until the source ends or
        Ctrl-C). Samples at or after it are left out of the map and of the listeners (the recorded
        samples.csv), so the session is exactly that long and its replay maps the same samples;
        raw.bin (written by the driver) keeps every byte.
    max_wall_s: stop after this many wall-clock seconds as well, whatever the device clock does
        (a unit whose clock never starts); ended_by is then "seconds (wall clock)".
    interval_s: map update period on the device clock (cfg.interval_s by default). Update k holds
        the samples with t_s < k * interval, so a replay gives the same updates as the live session;
        the final map never depends on it (exact fixed-point log-odds).
    export: path of the .npz written at the end (or None).
    progress: called about twice a second with a `Progress`, from the calling thread.
    shell: stream the spherical shell mesh (`object/shell`), recomputed when `shell_period_s` of
        device time has passed since the last one, and at the final update (it costs ~40 ms and
        ~40 kB per mesh, so not on every update of a fast interval).
    fuse_cloud: a depth-camera cloud (PLY / .npy, see app.fusion_cli) loaded at start: the session
        keeps a local map per finger plus vision, and the map streamed and exported is their fusion;
        each source is streamed under `world/map/sources/<name>` (issue 5).
    per_finger_maps: the same local maps per finger without a cloud (the fused map then equals the
        plain map bit for bit); a source is re-streamed only at updates that changed it.
    shape_period_s: measure the shape (`mapping.shape.measure`, 0.3-1 s) and stream `object/fit`
        every this many device seconds, at most once per this many wall seconds and within
        SHAPE_MAX_LOAD of the wall time (a fast replay does not spend its time fitting), only when
        streaming; None: at the end only. The final map is always measured: `SessionResult.shape`,
        the summary and the export use that one report.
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
        fuse_cloud: str | Path | None = None,
        per_finger_maps: bool = False,
        shape_period_s: float | None = 10.0,
        reconnect: bool = True,
        stop_event: threading.Event | None = None,
        max_wall_s: float | None = None,
    ) -> None:
        self.cfg = cfg
        self.max_wall_s = None if max_wall_s is None else float(max_wall_s)
        self._note = ""  # shown on the progress line (a stall, a lost link)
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
        from app.fusion_cli import grid_spec

        #: where the grid stands in the tracker frame; samples enter the map in its frame
        self.workspace = cfg.workspace()
        self.spec = grid_spec(cfg)
        #: the local maps per source when fusing (issue 5), else None
        self.fusion: FusedMap | None = None
        self._dirty_sources: set[str] = set()  # sources changed since they were last streamed
        if fuse_cloud is not None or per_finger_maps:
            from app.fusion_cli import build_fused_map, source_models
            from mapping.fusion import VISION, FusedMap

            if fuse_cloud is not None:
                self.fusion = build_fused_map(cfg, cloud_path=fuse_cloud)
                self._dirty_sources.add(VISION)
            else:
                self.fusion = FusedMap(self.spec, cfg.threshold, source_models(cfg, vision=False))
            #: the map that is streamed and exported: the fusion of the sources
            self.map = self.fusion.fused()
        else:
            self.map = ProbabilisticMap(
                self.spec, make_model(cfg.sensor_model, cfg.sigma_cm, cfg.p_hit), cfg.threshold
            )
        #: finger samples inserted / outside the workspace / non-finite (a fused map does not count)
        self.mapped = UpdateStats(0, 0, 0)
        self.pre = SamplePreprocessor(cfg)
        self.shape_period_s = None if shape_period_s is None else float(shape_period_s)
        self._last_shape_t = 0.0  # device time of the last shape measurement
        self._last_shape_wall = -math.inf
        self._last_shape_occupied = -1
        self._shape_cost_s = 0.0  # wall seconds the last measurement took
        self.shape_report: ShapeReport | None = None
        # object poses waiting for the next update (t_s (R,), translation (R, 3), quat_wxyz (R, 4))
        self._poses: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pose_next_t = -math.inf
        #: (update, t_s, centroid_ws_cm (3,)) per update, bounded.
        self.centroid_history: deque[tuple[int, float, np.ndarray]] = deque(maxlen=HISTORY_MAX)
        self.queue: queue.Queue[Any] = queue.Queue(maxsize=QUEUE_MAX)
        self.result = SessionResult()
        #: (t_s (N,), workspace xyz (N, 3), station (N,)) of mapped samples waiting for their update
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._k = 1  # index of the next interval boundary, at k * interval_s
        self._host_last = -math.inf  # host arrival time (monotonic s) of the newest sample drained
        self._t_last = 0.0  # newest device time taken into the session
        self._t_seen = 0.0  # newest device time received (may pass --seconds)
        self._acq: Any = None

    # ------------------------------------------------------------------ main loop
    def run(self) -> SessionResult:
        """Acquire, map and stream until the session ends; always finalises (see module doc)."""
        from devices.acquisition import AcquisitionThread

        # what the loop will import on first use (scipy, about a second on a busy machine), imported
        # before the samples flow: imported mid-session, it would stall an update by that long
        # (also so that a Ctrl-C cannot land inside a half-done import during the finish)
        if (self.shell and self.streamer.enabled) or self.export is not None:
            importlib.import_module("mapping.spherical")
        importlib.import_module("mapping.shape")  # the shape at the end, and every shape_period_s
        if self.export is not None:
            importlib.import_module("app.export")

        res = self.result
        t0 = time.monotonic()
        self.streamer.log_static()
        self.streamer.log_text("session", "session started", 0.0)
        acq = AcquisitionThread(
            self.source_factory, self.queue, listeners=self.listeners, reconnect=self.reconnect
        )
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
                if self.max_wall_s is not None and time.monotonic() - t0 >= self.max_wall_s:
                    log.warning(
                        "session stopped by the wall clock after %.1f s (device time %.1f s)",
                        time.monotonic() - t0,
                        self._t_seen,
                    )
                    res.ended_by = "seconds (wall clock)"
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
            # a second Ctrl-C (or SIGTERM) during the finish is counted, not raised: stopping
            # acquisition, closing the recording and the export always run to their end
            with InterruptShield() as shield:
                self._finish(acq, t0)
            res.interrupts_during_finish = shield.count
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
        self._note = ""
        self._t_seen = max(self._t_seen, float(np.max(batch.t_s)))
        if self.seconds is not None:
            batch = batch.select(batch.t_s < self.seconds)
            if not len(batch):
                return
        res.samples_received += len(batch)
        self._t_last = max(self._t_last, float(np.max(batch.t_s)))
        self._host_last = max(self._host_last, float(np.max(batch.host_t_s)))
        prep = self.pre.process(batch)
        res.finger_samples += len(prep.fingers)
        self.streamer.log_samples(prep.fingers, prep.contact_xyz_cm)
        self._take_prepared(prep)

    def _take_prepared(self, prep: Prepared) -> None:
        """Count what was dropped, keep the mapped samples (with their stations) and object poses."""
        res = self.result
        for k, v in prep.dropped.items():
            res.dropped[k] = res.dropped.get(k, 0) + int(v)
        if len(prep.map_t_s):
            self._pending.append(
                (
                    np.asarray(prep.map_t_s, dtype=np.float64),
                    np.asarray(prep.map_ws_cm, dtype=np.float64).reshape(-1, 3),
                    np.asarray(prep.map_station, dtype=np.int64),
                )
            )
        if prep.object_pose is not None and self.streamer.enabled:
            self._keep_poses(prep)

    def _keep_poses(self, prep: Prepared) -> None:
        """Object poses for `world/object_pose`, at most POSE_STREAM_HZ per device second."""
        pose = prep.object_pose
        assert pose is not None
        t = np.asarray(prep.object_pose_t_s, dtype=np.float64).reshape(-1)
        keep = np.zeros(t.shape[0], dtype=bool)
        for i, ti in enumerate(t):  # a few hundred per second at most
            if ti >= self._pose_next_t:
                keep[i] = True
                self._pose_next_t = ti + 1.0 / POSE_STREAM_HZ
        if keep.any():
            trans = np.asarray(pose.translation_cm, dtype=np.float64).reshape(-1, 3)
            quat = np.asarray(pose.quat_wxyz(), dtype=np.float64).reshape(-1, 4)
            self._poses.append((t[keep], trans[keep], quat[keep]))

    def _take_event(self, event: DeviceEvent) -> None:
        res = self.result
        res.events[event.kind] = res.events.get(event.kind, 0) + 1
        if event.kind == "identity":
            res.identity = event.message  # the recorder writes it to session.toml itself, at once
        # the progress line says at once what is wrong, until samples flow again
        if event.kind == "stalled":
            self._note = f"STALLED: {event.message}"
        elif event.kind == "link_lost":
            self._note = "link lost, reconnecting"
        elif event.kind in ("recovered", "reconnected"):
            self._note = ""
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
                    log.warning(
                        "device clock jumped to %.1f s: skipping %d empty update intervals",
                        k_first * self.interval_s,
                        k_first - self._k,
                    )
                    self._k = k_first
            boundary = self._k * self.interval_s
            started = time.monotonic()
            if math.isfinite(self._host_last):
                self.result.lag_s_max = max(self.result.lag_s_max, started - self._host_last)
            self._update(before_s=boundary, t_s=boundary)
            self.result.update_s_max = max(self.result.update_s_max, time.monotonic() - started)
            self._k += 1

    def _update(self, before_s: float | None, t_s: float, final: bool = False) -> None:
        """Insert pending samples with t < before_s (all when None), then stream the state."""
        take: list[tuple[np.ndarray, np.ndarray]] = []
        keep: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for t, xyz, st in self._pending:
            if before_s is None:
                take.append((xyz, st))
                continue
            m = t < before_s
            if m.all():
                take.append((xyz, st))
            elif m.any():
                take.append((xyz[m], st[m]))
                keep.append((t[~m], xyz[~m], st[~m]))
            else:
                keep.append((t, xyz, st))
        self._pending = keep
        if take:
            self._insert(np.concatenate([x for x, _ in take]), np.concatenate([s for _, s in take]))
        res = self.result
        res.updates += 1
        centroid = self.map.centroid_ws_cm()
        self.centroid_history.append((res.updates, float(t_s), centroid))
        verts = tris = None
        due = final or t_s - self._last_shell_t >= self.shell_period_s - 1e-9
        if self.shell and due and self.streamer.enabled and np.all(np.isfinite(centroid)):
            verts, tris = self._shell(centroid)
            self._last_shell_t = t_s
        self._stream_poses()
        self.streamer.log_update(
            MapSnapshot(
                update=res.updates,
                t_s=float(t_s),
                occupied_ws_cm=self.map.occupied_centres_ws_cm(),
                occupied_probability=self.map.occupied_probability(),
                centroid_ws_cm=centroid,
                samples_total=int(self.mapped.used),
                samples_received=res.finger_samples,
                shell_vertices_cm=verts,
                shell_triangles=tris,
            )
        )
        self._stream_sources(float(t_s), res.updates, final)
        if final:
            self.shape_report = self._measure()
            self.streamer.log_shape(self.shape_report, centroid, float(t_s), res.updates, final=True)
        elif self._shape_due(float(t_s)):
            self.streamer.log_shape(self._measure(), centroid, float(t_s), res.updates)
            self._last_shape_t = float(t_s)

    def _insert(self, xyz: np.ndarray, station: np.ndarray) -> None:
        """(N, 3) workspace cm samples into the map (or into their fingers' local maps when fusing)."""
        if self.fusion is not None:
            from app.fusion_cli import update_fingers

            st = update_fingers(self.fusion, self.cfg, xyz, station)
            self._dirty_sources.update(self.cfg.finger_name(s) for s in np.unique(station))
        else:
            st = self.map.update(xyz)
        m = self.mapped
        self.mapped = UpdateStats(m.used + st.used, m.outside + st.outside, m.nonfinite + st.nonfinite)

    def _stream_poses(self) -> None:
        if not self._poses:
            return
        t = np.concatenate([p[0] for p in self._poses])
        self.streamer.log_object_pose(
            t, np.concatenate([p[1] for p in self._poses]), np.concatenate([p[2] for p in self._poses])
        )
        self._poses = []

    def _stream_sources(self, t_s: float, update: int, final: bool) -> None:
        """Each changed fusion source's local map under `world/map/sources/<name>` (all at the end)."""
        if self.fusion is None or not self.streamer.enabled:
            return
        from app.fusion_cli import source_cells

        for name in self.fusion.names:
            if final or name in self._dirty_sources:
                self.streamer.log_source_map(name, t_s, update, *source_cells(self.fusion, name))
        self._dirty_sources.clear()

    def _shape_due(self, t_s: float) -> bool:
        """An intermediate shape measurement: streaming, the period passed (device and wall), and
        the occupied set has changed size since the last one."""
        if self.shape_period_s is None or not self.streamer.enabled:
            return False
        now = time.monotonic()
        wall_gap = max(self.shape_period_s, self._shape_cost_s / SHAPE_MAX_LOAD)
        if t_s - self._last_shape_t < self.shape_period_s - 1e-9 or now - self._last_shape_wall < wall_gap:
            return False
        if self.map.occupied_count == self._last_shape_occupied:
            return False
        self._last_shape_wall = now
        return True

    def _measure(self) -> ShapeReport:
        from mapping.shape import measure

        self._last_shape_occupied = self.map.occupied_count
        t0 = time.monotonic()
        report = measure(self.map, up=tuple(self.workspace.up_ws))
        self._shape_cost_s = time.monotonic() - t0
        return report

    def _shell(self, centroid_ws_cm: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The spherical shell mesh (object frame cm) of the current map, or (None, None)."""
        try:
            from mapping import spherical
        except ImportError:  # pragma: no cover - mapping.spherical not built yet
            return None, None
        radius, theta, phi = spherical.shell_radius_of_map(
            self.map, centroid_ws_cm, threshold=self.cfg.threshold, n_theta=SHELL_N_THETA, n_phi=SHELL_N_PHI
        )
        verts, tris = spherical.shell_mesh(radius, theta, phi)
        return verts, tris

    def _progress(self, elapsed_s: float, rate: float) -> Progress:
        return Progress(
            elapsed_s=elapsed_s,
            sensor_s=self._t_last,
            samples=self.result.finger_samples,
            samples_per_s=rate,
            occupied=self.map.occupied_count,
            queue_depth=self.queue.qsize(),
            updates=self.result.updates,
            note=self._note,
        )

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
        res.samples_used = int(self.mapped.used)
        res.samples_outside = int(self.mapped.outside)
        res.samples_nonfinite = int(self.mapped.nonfinite)
        res.occupied_count = int(self.map.occupied_count)
        res.shape = self.shape_report
        if self.fusion is not None:
            res.sources = {n: int(self.fusion.local(n).occupied_count) for n in self.fusion.names}
        res.centroid_ws_cm = self.map.centroid_ws_cm()
        res.sensor_s = self._t_last
        res.wall_s = time.monotonic() - t0
        res.export_path = self.export
        if self.recorder is not None:
            res.session_dir = Path(self.recorder.directory)
            rows = getattr(self.recorder, "rows", None)
            res.recorded_rows = None if rows is None else int(rows)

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
        # the finger samples still waiting for a reference sample, then every sample left
        # (including those past the last boundary) go into the final update
        self._take_prepared(self.pre.flush())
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

        extra: dict[str, Any] = {}
        if self.fusion is not None:
            extra["sources"] = np.array(self.fusion.names)
        # the shape report of the final update: measured once, the same numbers as the summary
        export_npz(
            self.export,
            self.map,
            samples_used=self.mapped.used,
            extra=extra,
            centroid_history=self.centroid_history,
            threshold=self.cfg.threshold,
            shape=self.shape_report,
            workspace=self.workspace,
        )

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
