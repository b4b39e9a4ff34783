"""Object-frame mapping with a reference station: a moving exploration, corrected through
app.preprocess, maps where the fixed one does.

Finger paths and the object's motion come from the simulator (devices.virtual.hand); the reference
sensor is mounted on the object's base and reports its pose with the tracker's noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.config import ConfigError, ExperimentConfig
from app.preprocess import REFERENCE_MAX_GAP_S, SamplePreprocessor
from devices.samples import SampleBatch
from devices.virtual import hand
from mapping.grid import GridSpec, ProbabilisticMap
from mapping.metrics import chamfer_cm
from mapping.sensor_models import make_model
from mapping.transforms import Pose, quat_wxyz_from_rotation, rotation_angle_deg, rotation_from_quat_wxyz

REF = 4
CFG = ExperimentConfig().replace(reference_station=REF, orientation=True)
SPEC = GridSpec(CFG.origin_cm, CFG.side_cm, CFG.cell_cm)
#: The reference sensor's mount on the object: on the bottle's base, 4.5 cm off its axis, turned 20 deg.
MOUNT_EULER_DEG = (20.0, 0.0, 0.0)
MOUNT_OFFSET_CM = np.array([0.0, 4.5, -1.0])


def _small_rotations(rng: np.random.Generator, n: int, sigma_deg: float) -> np.ndarray:
    """(n, 3, 3) rotations by rotation vectors with N(0, sigma_deg) components (tracker noise)."""
    v = rng.normal(0.0, np.deg2rad(sigma_deg), size=(n, 3))
    angle = np.linalg.norm(v, axis=1, keepdims=True)
    axis = v / np.maximum(angle, 1e-300)
    q = np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=1)
    return rotation_from_quat_wxyz(q)


def simulated_session(
    moving: bool,
    seed: int = 0,
    duration_s: float = 90.0,
    rate_hz: float = 15.0,
    obj: str = "bottle",
    ref_noise_deg: float = 0.15,
    ref_noise_cm: float = 0.2,
) -> tuple[SampleBatch, Pose]:
    """Polled cycles of stations 1-3 (fingers) then 4 (reference), frame counts, quaternions.

    Returns the batch and the true tracker_from_object (a stack, one pose per cycle).
    """
    t, st, xyz = hand.sample(obj, duration_s, rate_hz, seed=seed, moving=moving)
    ex = hand.exploration(obj, seed=seed)
    tt = np.unique(t)
    n_c = len(tt)
    if moving:
        r, tr = hand.ObjectMotion.random(ex.obj, seed, ex.reach_s).pose_at(tt)
        wfo = Pose(r, tr)
    else:
        wfo = Pose(np.repeat(np.eye(3)[None], n_c, 0), np.zeros((n_c, 3)))
    mount = Pose.from_euler_deg(MOUNT_EULER_DEG, ex.obj.base_centre_cm + MOUNT_OFFSET_CM)
    ref = wfo @ mount
    rng = np.random.default_rng([seed, 99])
    noisy_r = np.einsum("nij,njk->nik", _small_rotations(rng, n_c, ref_noise_deg), ref.rotation)
    q_ref = quat_wxyz_from_rotation(noisy_r)
    p_ref = ref.translation_cm + rng.normal(0.0, ref_noise_cm, (n_c, 3))
    n_f = len(ex.stations)
    times = np.concatenate([t.reshape(n_c, n_f), tt[:, None]], axis=1).ravel()
    stations = np.concatenate([st.reshape(n_c, n_f), np.full((n_c, 1), REF)], axis=1).ravel()
    pos = np.concatenate([xyz.reshape(n_c, n_f, 3), p_ref[:, None]], axis=1).reshape(-1, 3)
    finger_q = quat_wxyz_from_rotation(ex.orientations_object(tt).reshape(-1, 3, 3)).reshape(n_c, n_f, 4)
    quat = np.concatenate([finger_q, q_ref[:, None]], axis=1).reshape(-1, 4)
    frame = np.repeat(np.arange(n_c, dtype=np.int64), n_f + 1)
    return SampleBatch.from_arrays(times, stations, pos, frame=frame, quat_wxyz=quat), wfo


def run(
    batch: SampleBatch, cfg: ExperimentConfig, chunk: int | None = None
) -> tuple[np.ndarray, np.ndarray, dict[str, int], SamplePreprocessor]:
    """All mapped (xyz (N, 3), t (N,)) through a fresh preprocessor, in chunks of `chunk` rows."""
    pre = SamplePreprocessor(cfg)
    xs, ts, dropped = [], [], {}
    n = len(batch)
    step = n if chunk is None else chunk
    outs = [pre.process(batch.select(np.arange(s, min(n, s + step)))) for s in range(0, n, step)]
    outs.append(pre.flush())
    for p in outs:
        xs.append(p.map_xyz_cm)
        ts.append(p.map_t_s)
        for k, v in p.dropped.items():
            dropped[k] = dropped.get(k, 0) + v
    return np.concatenate(xs), np.concatenate(ts), dropped, pre


def build(xyz: np.ndarray, model: str) -> ProbabilisticMap:
    m = ProbabilisticMap(SPEC, make_model(model, CFG.sigma_cm, CFG.p_hit), CFG.threshold)
    m.update(xyz)
    return m


def compare(a: ProbabilisticMap, b: ProbabilisticMap) -> tuple[float, float]:
    """(Chamfer distance between occupied cell centres, centroid gap), cm."""
    ch = chamfer_cm(a.occupied_centres_ws_cm(), b.occupied_centres_ws_cm())
    return ch, float(np.linalg.norm(a.centroid_ws_cm() - b.centroid_ws_cm()))


@pytest.mark.parametrize("seed", [0, 3])
def test_moving_exploration_maps_where_the_fixed_one_does(seed: int) -> None:
    fixed, _ = simulated_session(False, seed)
    moving, wfo = simulated_session(True, seed)
    # the object really moves: tens of degrees and centimetres
    assert rotation_angle_deg(wfo.rotation).max() > 20.0
    assert np.abs(wfo.translation_cm).max() > 2.0
    xf, _, _, _ = run(fixed, CFG, chunk=61)
    xm, _, dm, _ = run(moving, CFG, chunk=61)
    assert set(dm) <= {"no_reference"}  # nothing is lost (no cycle is split at the start here)
    mf, mm = build(xf, "decay"), build(xm, "decay")
    ch, gap = compare(mf, mm)
    # the same exploration without correction: the motion smears the map
    raw = build(moving.select(moving.station != REF).xyz_cm, "decay")
    ch_raw, gap_raw = compare(mf, raw)
    print(
        f"seed {seed}: corrected Chamfer {ch:.3f} cm, centroid gap {gap:.3f} cm; "
        f"uncorrected Chamfer {ch_raw:.3f}, gap {gap_raw:.3f}; "
        f"cells {mf.occupied_count}/{mm.occupied_count}"
    )
    assert ch < CFG.cell_cm and gap < CFG.cell_cm
    assert ch_raw > 2 * CFG.cell_cm  # the check can fail: the uncorrected map does
    # the seed's own model, sparser, still lands within a cell
    pf, pm = build(xf, "paper"), build(xm, "paper")
    assert compare(pf, pm)[0] < CFG.cell_cm


def test_mapping_does_not_depend_on_the_batch_split() -> None:
    batch, _ = simulated_session(True, seed=1, duration_s=20.0)
    x1, t1, d1, _ = run(batch, CFG)
    for chunk in (61, 7, 4, 1):
        x, t, d, _ = run(batch, CFG, chunk=chunk)
        np.testing.assert_array_equal(t, t1)
        np.testing.assert_allclose(x, x1, rtol=0, atol=1e-12)
        assert d == d1


def test_the_first_cycle_is_kept_when_a_batch_ends_before_its_reference() -> None:
    batch, _ = simulated_session(True, seed=2, duration_s=2.0)
    pre = SamplePreprocessor(CFG)
    p0 = pre.process(batch.select(np.arange(3)))  # thumb, index, middle of cycle 0, no reference
    assert len(p0.map_t_s) == 0 and p0.dropped == {}
    p1 = pre.process(batch.select(np.arange(3, len(batch))))
    assert len(p1.map_t_s) == 3 * (len(batch) // 4)
    # the object frame is the reference pose at session start: cycle 0 maps (nearly) to itself, up
    # to the reference sensor's noise at that sample against the mean start pose
    assert np.linalg.norm(p1.map_xyz_cm[:3] - batch.xyz_cm[:3], axis=1).max() < 1.0


def test_start_pose_is_the_mean_of_the_first_reference_samples() -> None:
    batch, _ = simulated_session(True, seed=8, duration_s=2.0, rate_hz=240.0)
    pre = SamplePreprocessor(CFG)
    pre.process(batch)
    assert pre.tracker_from_ref0 is not None
    ex = hand.exploration("bottle", seed=8)
    true_ref0 = Pose.from_euler_deg(MOUNT_EULER_DEG, ex.obj.base_centre_cm + MOUNT_OFFSET_CM)
    err_cm = np.linalg.norm(pre.tracker_from_ref0.translation_cm - true_ref0.translation_cm)
    single_cm = np.linalg.norm(batch.xyz_cm[batch.station == REF][0] - true_ref0.translation_cm)
    err_deg = rotation_angle_deg(pre.tracker_from_ref0.rotation.T @ true_ref0.rotation)
    print(f"start pose error: {err_cm:.3f} cm, {err_deg:.3f} deg (first sample alone: {single_cm:.3f} cm)")
    # 49 samples in the 0.2 s window at 240 Hz: the 0.2 cm noise per axis averages to 0.03 cm
    assert err_cm < 0.12 and err_deg < 0.1


def test_object_pose_follows_the_object() -> None:
    batch, wfo = simulated_session(True, seed=4, duration_s=40.0)
    pre = SamplePreprocessor(CFG)
    p = pre.process(batch)
    assert p.object_pose is not None and len(p.object_pose) == len(wfo)
    np.testing.assert_allclose(p.object_pose_t_s, batch.t_s[batch.station == REF])
    # identity at the start (up to the reference's noise)...
    assert rotation_angle_deg(p.object_pose[0].rotation) < 0.6
    assert np.linalg.norm(p.object_pose[0].translation_cm) < 1.0
    # ...then the object's true motion, within the tracker's noise
    est = p.object_pose.inverse() @ wfo  # true x estimate^-1: identity if they agree
    assert rotation_angle_deg(est.rotation).max() < 1.5
    angle = rotation_angle_deg(p.object_pose.rotation)
    assert angle.max() > 20.0


def test_euler_only_reference_is_used_and_missing_orientation_is_an_error() -> None:
    from mapping.transforms import euler_deg_from_quat_wxyz

    batch, _ = simulated_session(True, seed=5, duration_s=10.0)
    x_q, _, _, _ = run(batch, CFG)
    euler = SampleBatch.from_arrays(
        batch.t_s,
        batch.station,
        batch.xyz_cm,
        frame=batch.frame,
        euler_deg=euler_deg_from_quat_wxyz(batch.quat_wxyz),
    )
    x_e, _, _, _ = run(euler, CFG)
    np.testing.assert_allclose(x_e, x_q, atol=1e-9)
    bare = SampleBatch.from_arrays(batch.t_s, batch.station, batch.xyz_cm, frame=batch.frame)
    with pytest.raises(ConfigError, match=r"reference_station is 4.*no orientation"):
        SamplePreprocessor(CFG).process(bare)


def test_samples_far_from_any_reference_sample_are_dropped() -> None:
    batch, _ = simulated_session(True, seed=6, duration_s=30.0)
    # the reference sensor drops out between 10 s and 20 s (unplugged)
    gone = (batch.station == REF) & (batch.t_s > 10.0) & (batch.t_s < 20.0)
    _, t, dropped, _ = run(batch.select(~gone), CFG, chunk=50)
    assert dropped.get("stale_reference", 0) > 0
    assert not np.any((t > 10.0 + REFERENCE_MAX_GAP_S) & (t < 20.0 - REFERENCE_MAX_GAP_S))
    n_fingers = int(np.sum(batch.station != REF))
    assert len(t) + dropped["stale_reference"] == n_fingers


def test_without_a_reference_station_nothing_moves() -> None:
    batch, _ = simulated_session(True, seed=7, duration_s=5.0)
    p = SamplePreprocessor(ExperimentConfig()).process(batch)
    np.testing.assert_array_equal(p.map_xyz_cm, batch.xyz_cm[batch.station != REF])
    assert p.object_pose is None and len(p.reference) == 0


# ----------------------------------------------------------------------------- end to end over the wire


def _acquire(moving: bool, until_s: float, seed: int = 0) -> SampleBatch:
    """Samples from the real driver over TCP from a virtual Liberty with a reference station."""
    import time

    driver = pytest.importorskip("devices.driver")
    from devices.virtual.server import VirtualLibertyServer

    batches: list[SampleBatch] = []
    with (
        VirtualLibertyServer(
            seed=seed, moving=moving, reference_station=REF, contact=True, speed=20.0
        ) as srv,
        driver.LibertyDriver(
            srv.url, stations=CFG.stations, continuous_hz=240, orientation=True, contact="stylus"
        ) as drv,
    ):
        deadline = time.monotonic() + 60.0
        t_max = -1.0
        while t_max < until_s:
            assert time.monotonic() < deadline, f"only {t_max:.1f} s of {until_s} s arrived in 60 s"
            b = drv.read(0.5)
            if b is not None and len(b):
                batches.append(b)
                t_max = max(t_max, float(b.t_s.max()))
    out = SampleBatch.concat(batches)
    return out.select(out.t_s <= until_s)


@pytest.mark.slow
def test_moving_object_through_the_real_driver_matches_the_fixed_one() -> None:
    until = 45.0
    fixed = _acquire(False, until)
    moving = _acquire(True, until)
    assert moving.quat_wxyz is not None
    assert set(np.unique(moving.station)) == {1, 2, 3, REF}
    assert set(np.unique(moving.stylus[moving.station != REF])) == {0, 1}
    # a loaded machine may lose cycles (the unit drops output the host does not read in time):
    # compare the same stretches of the exploration, the cycles both runs received
    common = np.intersect1d(fixed.frame, moving.frame)
    lost = len(np.union1d(fixed.frame, moving.frame)) - len(common)
    fixed = fixed.select(np.isin(fixed.frame, common))
    moving = moving.select(np.isin(moving.frame, common))
    cfg = CFG.replace(contact="stylus")  # the reference sensor and the contact switch together
    maps = []
    for batch in (fixed, moving):
        pre = SamplePreprocessor(cfg)
        xs = [
            pre.process(batch.select(np.arange(s, min(len(batch), s + 997)))).map_xyz_cm
            for s in range(0, len(batch), 997)
        ]
        xs.append(pre.flush().map_xyz_cm)
        maps.append(build(np.concatenate(xs), "decay"))
    ch, gap = compare(*maps)
    raw = build(moving.select((moving.station != REF) & (moving.stylus > 0)).xyz_cm, "decay")
    ch_raw, _ = compare(maps[0], raw)
    print(
        f"driver: corrected Chamfer {ch:.3f} cm, centroid gap {gap:.3f} cm; uncorrected {ch_raw:.3f}"
        f" ({len(common)} common cycles, {lost} in one run only)"
    )
    assert ch < CFG.cell_cm and gap < CFG.cell_cm
    assert ch_raw > CFG.cell_cm and ch_raw > 4 * ch  # uncorrected, the map is smeared
