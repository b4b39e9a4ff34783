"""`graspmap map RECORDING`: build the final map of a recorded exploration offline, print a summary
and write the exports (npz, PLY). The same model and intervals as a live session, as fast as numpy goes.
`graspmap map REC1 REC2 ... --table OUT.csv` maps a whole study, one row per session (app/study.py).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.config import ConfigError, ExperimentConfig, add_tip_offset_arg, load_config, with_tip_offsets
from app.progress import StderrProgress
from mapping.errors import MappingError
from mapping.grid import ProbabilisticMap, UpdateStats
from mapping.sensor_models import MODEL_NAMES, make_model

#: Samples per map update when no centroid history is kept.
BLOCK_SAMPLES = 1 << 20


def add_parser(subparsers: Any) -> None:
    """Register `graspmap map`."""
    p = subparsers.add_parser(
        "map",
        help="build the map of a recording (samples CSV or session directory)",
        description="Build the probabilistic map of a recorded exploration and print a summary.",
    )
    p.add_argument(
        "recordings",
        metavar="RECORDING",
        type=Path,
        nargs="+",
        help="samples CSV (time_s,sensor,x_cm,y_cm,z_cm,...) or a session directory; with --table, "
        "any number of them, or a directory holding sessions",
    )
    p.add_argument(
        "--table",
        metavar="OUT.csv",
        type=Path,
        help="map every RECORDING (in parallel, on every core) and write one row per session",
    )
    p.add_argument("--jobs", type=int, metavar="N", help="worker processes for --table (default: every core)")
    p.add_argument(
        "--config",
        metavar="F.toml",
        type=Path,
        help="experiment config (TOML; default: a session directory's session.toml)",
    )
    p.add_argument(
        "--origin", metavar="X,Y,Z", help="workspace minimum corner in tracker cm (overrides the config)"
    )
    p.add_argument("--sensor-model", choices=MODEL_NAMES, help="sensor model (default: config, paper)")
    p.add_argument(
        "--threshold", type=float, metavar="P", help="occupancy threshold 0.5 < P < 1 (default: config, 0.7)"
    )
    p.add_argument(
        "--interval",
        type=float,
        metavar="S",
        help="update interval in recording seconds, for the centroid history (default 1)",
    )
    add_tip_offset_arg(p)
    p.add_argument("--export", metavar="OUT.npz", type=Path, help="write the map as .npz")
    p.add_argument(
        "--ply",
        metavar="OUT.ply",
        type=Path,
        help="write occupied cell centres (tracker frame cm) with probability as PLY",
    )
    p.add_argument(
        "--fuse-cloud",
        metavar="CLOUD",
        type=Path,
        help="fuse a depth-camera cloud (PLY or .npy) with the fingers' maps",
    )
    p.add_argument(
        "--no-shape",
        action="store_true",
        help="skip the size and shape measurement (superquadric fit) in the summary and export",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    p.set_defaults(run=run)


def interval_bounds(t_s: np.ndarray, interval_s: float) -> np.ndarray:
    """Start indices of the runs of samples in the same interval of `interval_s` from the first sample."""
    if t_s.size == 0:
        return np.zeros(1, dtype=np.int64)
    k = np.floor((t_s - t_s[0]) / interval_s)
    return np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1]).astype(np.int64)


def build_map(
    cfg: ExperimentConfig,
    xyz_cm: np.ndarray,
    station: np.ndarray,
    t_s: np.ndarray,
    *,
    cloud: Path | None = None,
    progress: StderrProgress | None = None,
    history: bool = True,
) -> tuple[ProbabilisticMap, UpdateStats, np.ndarray, np.ndarray]:
    """The final map of (N, 3) workspace-cm finger samples (`Prepared.map_ws_cm`), interval by interval.

    Returns (map, update totals, centroid history (K, 3) workspace cm, its times (K,) s). Without
    `history` the samples go in large blocks and the history is empty: the map is bit-identical
    however the samples are split, and an hour at 240 Hz has 3600 intervals of per-call overhead.
    """
    fused = None
    if cloud is not None:
        from app.fusion_cli import build_fused_map, update_fingers

        fused = build_fused_map(cfg, cloud_path=cloud)
        pmap = fused.fused()
    else:
        from app.fusion_cli import grid_spec

        pmap = ProbabilisticMap(
            grid_spec(cfg), make_model(cfg.sensor_model, cfg.sigma_cm, cfg.p_hit), cfg.threshold
        )
    if history:
        bounds = np.append(interval_bounds(t_s, cfg.interval_s), t_s.size)
    else:
        bounds = np.append(np.arange(0, t_s.size, BLOCK_SAMPLES), t_s.size)
    used = outside = nonfinite = 0
    centroids: list[np.ndarray] = []
    centroids_t: list[float] = []
    n = t_s.size
    start = 0
    for i in range(1, bounds.size):
        end = int(bounds[i])
        if end <= start:
            continue
        if fused is not None:
            st = update_fingers(fused, cfg, xyz_cm[start:end], station[start:end])
        else:
            st = pmap.update(xyz_cm[start:end])
        used += st.used
        outside += st.outside
        nonfinite += st.nonfinite
        if history:
            centroids.append(pmap.centroid_ws_cm())
            centroids_t.append(float(t_s[end - 1]))
        if progress is not None:
            progress("mapping", end / n)
        start = end
    hist = np.array(centroids).reshape(-1, 3)
    return pmap, UpdateStats(used, outside, nonfinite), hist, np.array(centroids_t)


@dataclass(frozen=True)
class MappedRecording:
    """One recording mapped as `graspmap map` maps it (before any output is written)."""

    cfg: ExperimentConfig
    loaded: Any  # devices.io.csv.LoadedSamples
    prepared: Any  # app.preprocess.Prepared
    pmap: ProbabilisticMap
    totals: UpdateStats
    history: np.ndarray
    history_t: np.ndarray
    shape: Any  # mapping.shape.ShapeReport | None


def map_recording(
    recording: Path,
    args: argparse.Namespace,
    *,
    progress: StderrProgress | None = None,
    history: bool = False,
) -> MappedRecording:
    """Config (a session's own session.toml unless --config), load, preprocess, map and, unless
    `args.no_shape`, measure one recording. Known failures raise."""
    from app.preprocess import SamplePreprocessor
    from devices.io.csv import load_samples

    config_path = args.config
    if config_path is None and recording.is_dir():
        # a session directory carries the config it was recorded with (origin, fingers, ...)
        saved = recording / "session.toml"
        config_path = saved if saved.is_file() else None
    cfg = with_tip_offsets(
        load_config(
            config_path,
            {
                "origin_cm": args.origin,
                "sensor_model": args.sensor_model,
                "threshold": args.threshold,
                "interval_s": args.interval,
            },
        ),
        args.tip_offset,
    )
    reading = None if progress is None else (lambda f: progress("reading", f))
    loaded = load_samples(recording, progress=reading)
    prepared = SamplePreprocessor(cfg).process(loaded.batch)
    pmap, totals, hist, hist_t = build_map(
        cfg,
        prepared.map_ws_cm,
        prepared.map_station,
        prepared.map_t_s,
        cloud=args.fuse_cloud,
        progress=progress,
        history=history,
    )
    shape = None
    if not args.no_shape:
        from mapping.shape import measure

        shape = measure(pmap, up=tuple(cfg.workspace().up_ws))
    return MappedRecording(cfg, loaded, prepared, pmap, totals, hist, hist_t, shape)


def run(args: argparse.Namespace) -> int:
    """Load, preprocess, map, summarise, export (or, with --table, a study). Known failures raise
    (main prints one line)."""
    from app.export import export_npz, summary_lines

    if args.table is not None:
        from app.study import run_study

        return run_study(args)
    if len(args.recordings) != 1:
        raise ConfigError(
            f"got {len(args.recordings)} recordings, expected one (add --table OUT.csv to map many)"
        )
    recording = args.recordings[0]
    for out in (args.export, args.ply):
        if out is not None and not (out.parent if str(out.parent) else Path(".")).is_dir():
            raise MappingError(f"cannot write {out}: directory {out.parent} does not exist")
    progress = StderrProgress(sys.stderr, "graspmap map", enabled=not args.no_progress)
    # only the npz holds the centroid history
    done = map_recording(recording, args, progress=progress, history=args.export is not None)
    progress.done()
    cfg, loaded, prepared, pmap, totals = done.cfg, done.loaded, done.prepared, done.pmap, done.totals
    workspace = cfg.workspace()
    lines = summary_lines(
        pmap,
        samples_read=loaded.rows,
        skipped_nonfinite=loaded.skipped_nonfinite,
        dropped=prepared.dropped,
        mapped=totals,
        workspace=workspace,
    )
    shape = done.shape
    if shape is not None:
        lines += shape.summary_lines()
    others = len(loaded.batch) - len(prepared.fingers)
    if others:
        lines.insert(1, f"samples of other stations (not fingers): {others}")
    if args.export is not None:
        export_npz(
            args.export,
            pmap,
            samples_used=totals.used,
            shape=shape if shape is not None else False,
            workspace=workspace,
            extra={
                "centroid_history_cm": done.history,
                "centroid_history_t_s": done.history_t,
                "sensor_model": cfg.sensor_model,
                "sigma_cm": cfg.sigma_cm,
            },
        )
        lines.append(f"wrote {args.export}")
    if args.ply is not None:
        from mapping.pointcloud import write_ply

        write_ply(args.ply, workspace.to_tracker(pmap.occupied_centres_ws_cm()), pmap.occupied_probability())
        lines.append(f"wrote {args.ply}")
    print("\n".join(lines))
    return 0
