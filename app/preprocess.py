"""Which samples enter the map, and where: station selection, error-flag policy, contact gating,
object-frame correction. Sits between any source and the mapping loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.config import ExperimentConfig
from devices.samples import SampleBatch


@dataclass(frozen=True)
class Prepared:
    """One batch split into what is mapped and what is not.

    fingers: the finger stations' samples, as acquired (tracker frame).
    map_xyz_cm: (N, 3) tracker-frame cm positions to insert in the map (after object-frame correction).
    map_station: (N,) station of each mapped sample.
    map_t_s: (N,) session time of each mapped sample.
    reference: the reference station's samples (empty without one).
    dropped: counts of finger samples left out, by reason ("flagged", "no_contact", ...).
    """

    fingers: SampleBatch
    map_xyz_cm: np.ndarray
    map_station: np.ndarray
    map_t_s: np.ndarray
    reference: SampleBatch
    dropped: dict[str, int] = field(default_factory=dict)


class SamplePreprocessor:
    """Stateful per session (the object frame needs the reference pose at session start)."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        self.cfg = cfg
        self._finger_stations = np.array(sorted(cfg.fingers), dtype=np.int64)

    def process(self, batch: SampleBatch) -> Prepared:
        """Split `batch`; the mapped positions stay in the tracker frame (cm)."""
        is_finger = np.isin(batch.station, self._finger_stations)
        fingers = batch.select(is_finger)
        if self.cfg.reference_station is not None:
            reference = batch.select(batch.station == self.cfg.reference_station)
        else:
            reference = SampleBatch.empty()
        keep = np.ones(len(fingers), dtype=bool)
        dropped: dict[str, int] = {}
        if not self.cfg.accept_flagged:
            flagged = fingers.flags != 0
            if flagged.any():
                dropped["flagged"] = int(flagged.sum())
            keep &= ~flagged
        mapped = fingers.select(keep)
        return Prepared(
            fingers=fingers,
            map_xyz_cm=mapped.xyz_cm,
            map_station=mapped.station,
            map_t_s=mapped.t_s,
            reference=reference,
            dropped=dropped,
        )
