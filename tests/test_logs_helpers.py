"""Shared builders for the tests/test_logs_*.py files: a small seeded walk and a run logged from it."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets.records import (
    CameraModel,
    FloorZone,
    GroundTruth,
    ImuData,
    ImuModel,
    Led,
    Room,
    Trajectory,
    VlpFixes,
    Waypoints,
)
from datasets.recording import RecordingWriter, read_recording

W, H = 48, 32
N_FRAMES = 13
N_IMU = 61
T0_NS = 2_000_000_000
CONFIG = {"estimators": ["fused", "vlp", "pdr"], "vlp": {"n_window": 25, "layout": "grid3", "min_snr": 3.5},
          "fusion": {"gate_chi2": 11.345, "sigma": [0.1, 0.2, 0.3]}, "nested": {"empty": [], "none": None}}


@dataclass(frozen=True)
class FakeLayout:
    rows: tuple
    cols: tuple


@dataclass(frozen=True)
class FakeVlpResult:
    """Stands in for vlp.estimator's result: any dataclass with t_ns (and arrival_t_ns) is logged."""

    t_ns: int
    arrival_t_ns: int
    amplitude: np.ndarray  # (POI, LED)
    range_m: np.ndarray
    layout: FakeLayout
    accepted: bool
    reason: str
    material: tuple


@dataclass(frozen=True)
class FakeStep:
    t_ns: int
    length_m: float
    heading_rad: float


def make_walk(root: Path, *, depth: int = 8, seed: int = 11) -> Path:
    rng = np.random.default_rng(seed)
    room = Room(
        ceiling_height_m=2.6,
        floor_bounds_m=np.array([[0.0, 0.0], [4.0, 4.0]]),
        leds=tuple(Led(i, np.array(p, dtype=float), f, power=1.0 + 0.1 * i, phase_rad=0.3 * i)
                   for i, (p, f) in enumerate([((1.0, 0.5, 2.6), 101), ((1.0, 3.0, 2.6), 106),
                                               ((3.2, 0.5, 2.6), 113), ((3.2, 3.0, 2.6), 120)])),
        floor_default="white_mat",
        zones=(FloorZone("glossy_wood", np.array([[2.0, 0.0], [4.0, 0.0], [4.0, 2.0], [2.0, 2.0]])),),
    )
    cam = CameraModel(50.0, (W, H), np.array([40.1, 40.2, 23.5, 15.5]), np.array([0.01, -0.002, 0.0001, 0.0]),
                      np.array([[1.0, 0, 0, 0.01], [0, -1.0, 0, 0.02], [0, 0, -1.0, 0.0], [0, 0, 0, 1.0]]),
                      0.002, 2.0e-5, "srgb")
    imu_model = ImuModel(200.0, 1.2e-4, 2.0e-5, 1.6e-3, 3.0e-4)
    t = T0_NS + np.arange(N_IMU, dtype=np.int64) * 5_000_000 + rng.integers(0, 1000, N_IMU)
    imu = ImuData(t, rng.normal(0, 0.01, (N_IMU, 3)), rng.normal([0, 0, 9.81], 0.02, (N_IMU, 3)))
    q = rng.normal(size=(N_IMU, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gt = GroundTruth(t, rng.uniform(0, 4, (N_IMU, 3)), q, rng.normal(0, 1, (N_IMU, 3)),
                     rng.normal(0, 1e-3, (N_IMU, 3)), rng.normal(0, 1e-2, (N_IMU, 3)))
    writer = RecordingWriter(root, room=room, camera=cam, imu_model=imu_model)
    top = 255 if depth == 8 else 65535
    dtype = np.uint8 if depth == 8 else np.uint16
    for i in range(N_FRAMES):
        writer.add_frame(T0_NS + i * 20_000_000, rng.integers(0, top + 1, (H, W)).astype(dtype))
    vlp = VlpFixes(t[::20], rng.uniform(0, 4, (len(t[::20]), 3)), np.array([[0.1, 0.2, np.nan]] * len(t[::20])))
    wp = Waypoints(t[[0, 30]], np.array([[1.0, 2.0, np.nan], [2.0, 3.0, 0.0]]))
    return writer.finish(imu, gt, vlp, wp)


def vlp_results(rec, n: int = 4) -> list[FakeVlpResult]:
    layout = FakeLayout(rows=((2, 10), (12, 20), (22, 30)), cols=((3, 11), (18, 26), (33, 41)))
    out = []
    for k in range(n):
        t = int(rec.frames.t_ns[2 + 2 * k])
        amp = np.arange(12, dtype=float).reshape(3, 4) * (k + 1)
        if k == 1:
            amp[0, 0] = np.nan  # non-finite -> null in JSON
        out.append(FakeVlpResult(t, t + 300_000_000, amp, np.linspace(1.0, 2.0, 4) + k, layout,
                                 k != 2, "ok" if k != 2 else "nis 31.2 > gate 11.3", ("white_mat", "glossy_wood")))
    return out


def trajectories(rec) -> dict[str, Trajectory]:
    t = rec.imu.t_ns[::3]
    n = len(t)
    rng = np.random.default_rng(5)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    cov = np.einsum("nij,nkj->nik", *(2 * [rng.normal(0, 0.1, (n, 3, 3))]))
    fused = Trajectory("fused", t, rng.uniform(0, 4, (n, 3)), q, cov)
    vlp = Trajectory("vlp", rec.vlp.t_ns, rec.vlp.p_m, None, None)
    return {"fused": fused, "vlp": vlp}


def log_run(observer, rec, *, interrupt_after: int | None = None) -> None:
    """What the replay driver does, in its order; ``close`` in ``finally``."""
    try:
        observer.on_config(CONFIG)
        observer.on_recording(rec)
        for r in vlp_results(rec):
            observer.on_vlp(r)
        for i, t in enumerate(rec.imu.t_ns[5:35:10]):
            observer.on_filter(int(t), {"p_m": np.array([1.0, 2.0, 0.5]), "bias": np.zeros(3)}, np.full(15, 0.01 * (i + 1)),
                               np.array([0.1, -0.2, 0.05]), 1.5 + i, i != 1, "accepted" if i != 1 else "chi2 gate")
        for k, t in enumerate(rec.imu.t_ns[10:60:25]):
            observer.on_pdr_step(FakeStep(int(t), 0.7 + 0.01 * k, 0.1 * k))
        for name, traj in trajectories(rec).items():
            if interrupt_after is None:
                observer.on_trajectory(name, traj)
                continue
            for i in range(len(traj)):
                if i == interrupt_after:
                    raise KeyboardInterrupt
                observer.on_estimate(name, int(traj.t_ns[i]), traj.p_m[i], traj.q_wxyz[i], traj.cov_p[i])
    finally:
        observer.close()


def read_walk(root: Path):
    return read_recording(root, check_frames=True)


@dataclass(frozen=True)
class FakeFixLog:
    """Mirrors fusion.eskf.FixLog's fields."""

    index: int
    t_ns: int
    arrival_t_ns: int
    applied_t_ns: int
    kind: str
    nis: float
    threshold: float
    accepted: bool
    reason: str


@dataclass(frozen=True)
class FakeFusedResult:
    """Mirrors fusion.run.FusedResult's logged fields."""

    trajectory: Trajectory
    velocity_m_s: np.ndarray
    accel_bias_m_s2: np.ndarray
    gyro_bias_rad_s: np.ndarray
    cov_diag: np.ndarray
    logs: tuple


@dataclass(frozen=True)
class FakeStepLog:
    t_ns: np.ndarray
    length_m: np.ndarray
    heading_rad: np.ndarray
    p_m: np.ndarray


@dataclass(frozen=True)
class FakeStepEvents:
    t_ns: np.ndarray
    accel_peak_to_peak: np.ndarray


@dataclass(frozen=True)
class FakePdrResult:
    trajectory: Trajectory
    steps: FakeStepEvents
    log: FakeStepLog


def fused_result(rec) -> FakeFusedResult:
    traj = trajectories(rec)["fused"]
    n = len(traj)
    rng = np.random.default_rng(9)
    logs = (FakeFixLog(-1, int(traj.t_ns[0]), int(traj.t_ns[0]), int(traj.t_ns[0]), "pose", 0.0, float("inf"), True, "init"),
            FakeFixLog(0, int(traj.t_ns[3]), int(traj.t_ns[5]), int(traj.t_ns[5]), "pose", 4.25, 12.6, True, "ok"),
            FakeFixLog(1, int(traj.t_ns[7]), int(traj.t_ns[9]), int(traj.t_ns[9]), "pose", 40.5, 12.6, False, "gate"))
    return FakeFusedResult(traj, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                           rng.uniform(0.01, 0.1, (n, 15)), logs)


def pdr_result(rec) -> FakePdrResult:
    t = rec.imu.t_ns[[12, 30, 48]]
    log = FakeStepLog(t, np.array([0.71, 0.69, 0.73]), np.array([0.1, 0.2, -0.3]), np.arange(9.0).reshape(3, 3))
    return FakePdrResult(Trajectory("pdr", t, log.p_m), FakeStepEvents(t, np.array([3.0, 2.5, 2.75])), log)
