"""Helpers behind `--fuse-cloud CLOUD` in `graspmap map`, `live` and `replay`: load a depth-camera cloud
into the tracker frame and build the fused map (one local map per finger plus vision, issue 5).

How a command uses them (the cloud is loaded once, at start):

    fmap = build_fused_map(cfg, cloud_path=args.fuse_cloud)      # vision already inserted
    ...
    prepared = preprocessor.process(batch)                         # every interval
    update_fingers(fmap, cfg, prepared.map_ws_cm, prepared.map_station)
    final = fmap.fused()                                           # the map to export / stream
    for name in fmap.names: streamer.log_source_map(name, t, k, *source_cells(fmap, name))
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from app.config import ConfigError, ExperimentConfig
from mapping.errors import MappingError
from mapping.fusion import VISION, CloudModel, FusedMap
from mapping.grid import GridSpec, UpdateStats
from mapping.pointcloud import read_cloud
from mapping.sensor_models import SensorModel, make_model
from mapping.transforms import Pose

log = logging.getLogger(__name__)
#: A cloud spanning less than this many cm is almost surely not in centimetres (a metre cloud of a
#: 30 cm object spans 0.3).
CLOUD_MIN_SPAN_CM = 2.0


def grid_spec(cfg: ExperimentConfig) -> GridSpec:
    """The workspace grid of `cfg`, in the workspace frame (its minimum corner at the origin): it
    takes workspace-frame points (`Prepared.map_ws_cm`); `cfg.workspace()` places it in the tracker's."""
    return GridSpec(origin_cm=(0.0, 0.0, 0.0), side_cm=cfg.side_cm, cell_cm=cfg.cell_cm)


def tracker_from_camera(cfg: ExperimentConfig) -> Pose:
    """The camera's rigid pose from the config (`tracker_from_camera`, or the inverse of
    `camera_from_tracker`); identity when neither is set. Raises ConfigError if it is not rigid."""
    for name, invert in (("tracker_from_camera", False), ("camera_from_tracker", True)):
        values = getattr(cfg, name)
        if values is None:
            continue
        try:
            pose = Pose.from_matrix(np.asarray(values, dtype=np.float64))
        except MappingError as err:
            raise ConfigError(f"config {name}: {err}") from None
        return pose.inverse() if invert else pose
    return Pose.identity()


def load_vision_cloud(path: str | Path, cfg: ExperimentConfig) -> np.ndarray:
    """A depth-camera cloud as (N, 3) tracker-frame cm.

    path: PLY (ascii or binary_little_endian) or `.npy` (N, 3), in camera-frame cm (tracker-frame cm when
    the config gives no camera transform). Non-finite points (a depth camera's holes) are dropped.
    Raises MappingError naming the file for an unreadable or empty cloud.
    """
    xyz = np.asarray(read_cloud(path), dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise MappingError(f"cloud {path} has shape {xyz.shape}, expected (N, 3) points")
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if xyz.shape[0] == 0:
        raise MappingError(f"cloud {path} has no finite points, expected at least one")
    return tracker_from_camera(cfg).apply(xyz).reshape(-1, 3)


def source_models(cfg: ExperimentConfig, *, vision: bool = True) -> dict[str, SensorModel]:
    """One source per finger (the config's sensor model and sigma) and, if `vision`, the camera
    (`CloudModel` with `cloud_sigma_cm`)."""
    sources: dict[str, SensorModel] = {
        cfg.finger_name(st): make_model(cfg.sensor_model, cfg.sigma_cm, cfg.p_hit)
        for st in sorted(cfg.fingers)
    }
    if vision:
        sources[VISION] = CloudModel(cfg.cloud_sigma_cm, cfg.p_hit)
    return sources


def build_fused_map(
    cfg: ExperimentConfig, cloud_path: str | Path | None = None, *, cloud_tracker_cm: np.ndarray | None = None
) -> FusedMap:
    """A FusedMap with a local map per finger and one for vision, the cloud already inserted.

    Give the cloud as a file (`cloud_path`, read by `load_vision_cloud`) or as (N, 3) tracker-frame cm
    points (`cloud_tracker_cm`), or neither (the vision map stays at the prior).
    """
    if cloud_path is not None and cloud_tracker_cm is not None:
        raise ConfigError("give the vision cloud as a path or as points, not both")
    fmap = FusedMap(grid_spec(cfg), cfg.threshold, source_models(cfg))
    if cloud_path is not None:
        cloud_tracker_cm = load_vision_cloud(cloud_path, cfg)
    if cloud_tracker_cm is not None:
        xyz = np.asarray(cloud_tracker_cm, dtype=np.float64).reshape(-1, 3)
        stats = fmap.update(VISION, cfg.workspace().to_workspace(xyz))
        _warn_if_cloud_misses(xyz, stats, cfg, cloud_path)
    return fmap


def _warn_if_cloud_misses(xyz: np.ndarray, stats: UpdateStats, cfg: ExperimentConfig, path: object) -> None:
    """A cloud that adds nothing, or is far smaller than an object, is a unit or pose mistake: say so."""
    name = f"cloud {path}" if path is not None else "the vision cloud"
    finite = xyz[np.isfinite(xyz).all(axis=1)]
    span = float(np.max(np.ptp(finite, axis=0))) if len(finite) else 0.0
    if len(finite) > 1 and span < CLOUD_MIN_SPAN_CM:
        log.warning(
            "%s spans only %.3g units across: is it in metres? Clouds must be in centimetres "
            "(%d of %d points fall in the workspace)",
            name,
            span,
            stats.used,
            len(xyz),
        )
    elif stats.used == 0:
        log.warning(
            "%s: none of its %d points fall in the workspace (%s, side %g cm); "
            "check its units (cm) and the camera pose",
            name,
            len(xyz),
            cfg.workspace().describe(),
            cfg.side_cm,
        )


def update_fingers(
    fmap: FusedMap, cfg: ExperimentConfig, xyz_cm: np.ndarray, station: np.ndarray
) -> UpdateStats:
    """Insert mapped finger samples ((N, 3) workspace cm, (N,) station; e.g. a Prepared's map_ws_cm and
    map_station) into their fingers' local maps; returns the totals over fingers."""
    names = {int(st): cfg.finger_name(st) for st in cfg.fingers}
    per = fmap.update_by_station(xyz_cm, station, names)
    return UpdateStats(
        sum(s.used for s in per.values()),
        sum(s.outside for s in per.values()),
        sum(s.nonfinite for s in per.values()),
    )


def source_cells(fmap: FusedMap, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(occupied cell centres (M, 3) workspace cm, their probability (M,)) of one local map, the
    arguments `RerunStreamer.log_source_map` takes after `name, t_s, update`."""
    m = fmap.local(name)
    return m.occupied_centres_ws_cm(), m.occupied_probability()
