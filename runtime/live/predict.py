"""Predicted poses: each keypoint carried forward to the moment its message is sent.

Every output of a live run is late by capture -> send (17-80 ms here). With ``--predict-ms
N`` the publishers, processors and triggers see each target's pose extrapolated N ms past
the frame's capture; ``--predict auto`` extrapolates to the moment of prediction (the
frame's capture -> pose time, measured on every frame: what the outputs are late by). The
rows keep the measured pose. Two models, per target and keypoint:

- ``velocity``: the last two measurements' velocity (none when either is missing or they
  are more than ``max_gap_s`` apart: the keypoint stays where it was measured);
- ``kalman``: a constant-velocity Kalman filter (state x, y, vx, vy; white acceleration
  ``q`` px^2/s^3, measurement noise ``r`` px^2), reset after ``max_gap_s`` without a
  measurement.

A keypoint that is missing or under ``pcutoff`` on the frame is never predicted (it stays
as the tracker gave it); a lost target is passed on unchanged. The box moves with its
centre's velocity (``velocity``) or the keypoints' mean motion (``kalman``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..results import FrameResult, TargetResult
from ..tracking.pipeline import Sink
from .timing import FrameClock

MODELS = ("velocity", "kalman")


@dataclass(frozen=True)
class PredictConfig:
    """``--predict-ms`` / ``--predict auto`` and the model (module doc)."""

    horizon_ms: float | None = None  # None: auto (capture -> now, on every frame)
    model: str = "kalman"
    max_gap_s: float = 0.25
    # the Kalman filter's white acceleration (px^2/s^3) and measurement noise (px^2): the
    # least error at +40 ms on the fly labels' training frames (benchmarks/predict.py)
    q: float = 1.0e3
    r: float = 16.0

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise InputError(f"--predict-model must be one of {', '.join(MODELS)}, got "
                             f"{self.model!r}")  # fmt: skip
        h = self.horizon_ms
        if h is not None and not (math.isfinite(h) and 0 <= h <= 1000):
            raise InputError(f"--predict-ms must be between 0 and 1000, got {h:g}")


class _Velocity:
    """Constant velocity from the last two measurements of each keypoint."""

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = max_gap_s
        self.t = math.nan
        self.xy: np.ndarray | None = None  # (K + 1, 2): keypoints, then the box centre
        self.v: np.ndarray | None = None

    def update(self, t: float, xy: np.ndarray) -> None:
        if self.xy is not None and 0 < t - self.t <= self.max_gap_s:
            self.v = (xy - self.xy) / (t - self.t)  # NaN where either is missing
        else:
            self.v = None
        self.t, self.xy = t, xy

    def ahead(self, seconds: float) -> np.ndarray:
        """The displacement of each point ``seconds`` after the last measurement (0: none)."""
        if self.v is None or self.xy is None:
            return np.zeros((0, 2))
        return np.nan_to_num(self.v * seconds)


class _Kalman:
    """A constant-velocity Kalman filter per point (state x, y, vx, vy)."""

    def __init__(self, max_gap_s: float, q: float, r: float) -> None:
        self.max_gap_s, self.q, self.r = max_gap_s, q, r
        self.t = math.nan
        self.x: np.ndarray | None = None  # (P, 4)
        self.p: np.ndarray | None = None  # (P, 4, 4)
        self.seen: np.ndarray | None = None  # (P,) the time each point was last measured

    @staticmethod
    def _f(dt: float) -> np.ndarray:
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        return f

    def _qm(self, dt: float) -> np.ndarray:
        a, b, c = dt**3 / 3.0, dt**2 / 2.0, dt
        return self.q * np.array([[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]])

    def update(self, t: float, xy: np.ndarray) -> None:
        n = len(xy)
        if self.x is None or self.p is None or self.seen is None or len(self.x) != n:
            self.x, self.p = np.zeros((n, 4)), np.zeros((n, 4, 4))
            self.seen = np.full(n, -math.inf)
        dt = t - self.t if math.isfinite(self.t) else 0.0
        if dt > 0:
            f = self._f(dt)
            self.x = self.x @ f.T
            self.p = f @ self.p @ f.T + self._qm(dt)
        self.t = t
        have = np.isfinite(xy).all(axis=1)
        fresh = have & (t - self.seen > self.max_gap_s)  # first or stale: start again
        self.x[fresh] = np.c_[xy[fresh], np.zeros((int(fresh.sum()), 2))]
        self.p[fresh] = np.diag([self.r, self.r, 1e6, 1e6])
        upd = have & ~fresh
        if upd.any():
            p = self.p[upd]
            s = p[:, :2, :2] + self.r * np.eye(2)
            k = p[:, :, :2] @ np.linalg.inv(s)  # (U, 4, 2)
            y = xy[upd] - self.x[upd, :2]
            self.x[upd] = self.x[upd] + (k @ y[:, :, None])[:, :, 0]
            self.p[upd] = p - k @ p[:, :2, :]
        self.seen[have] = t

    def ahead(self, seconds: float) -> np.ndarray:
        """The displacement of each point ``seconds`` after the last update, from the
        filtered position (so it includes the filter's correction of the measurement)."""
        if self.x is None or self.seen is None:
            return np.zeros((0, 2))
        live = (self.t - self.seen) <= self.max_gap_s
        d = self.x[:, 2:] * seconds
        d[~live] = 0.0
        return d


class Predictor:
    """Per-target models fed with each tracked frame; :meth:`predict` moves a result ahead."""

    def __init__(self, config: PredictConfig, pcutoff: float | None) -> None:
        self.config, self.pcutoff = config, pcutoff
        self.models: dict[str, _Velocity | _Kalman] = {}

    def _points(self, t: TargetResult) -> tuple[np.ndarray, np.ndarray]:
        """(K + 1, 2) points (keypoints, box centre; NaN where not to be used) and the mask
        of the keypoints that may move."""
        kp = np.asarray(t.keypoints, float).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            ok = kp[:, 2] >= self.pcutoff if self.pcutoff is not None else np.isfinite(kp[:, 2])
        ok &= np.isfinite(kp[:, :2]).all(axis=1)
        b = np.asarray(t.box_xyxy, float).reshape(4)
        xy = np.vstack([np.where(ok[:, None], kp[:, :2], np.nan), [(b[:2] + b[2:]) / 2.0]])
        return xy, ok

    def _model(self, tid: str) -> _Velocity | _Kalman:
        c = self.config
        if tid not in self.models:
            self.models[tid] = (_Velocity(c.max_gap_s) if c.model == "velocity"
                                else _Kalman(c.max_gap_s, c.q, c.r))  # fmt: skip
        return self.models[tid]

    def update(self, t: float, result: FrameResult | None) -> None:
        """Feed the measured pose of a frame captured at ``t`` s (None: nothing measured)."""
        if result is None:
            return
        for tr in result.targets:
            xy, _ = self._points(tr)
            if tr.lost:
                xy[:] = np.nan
            self._model(tr.target_id).update(t, xy)

    def predict(self, result: FrameResult | None, seconds: float) -> FrameResult | None:
        """``result`` with every usable keypoint (and the box) moved ``seconds`` ahead."""
        if result is None or seconds <= 0:
            return result
        out = []
        for tr in result.targets:
            model = self.models.get(tr.target_id)
            d = model.ahead(seconds) if model is not None and not tr.lost else np.zeros((0, 2))
            if not len(d):
                out.append(tr)
                continue
            _, ok = self._points(tr)
            kp = np.array(tr.keypoints, float).reshape(-1, 3)
            kp[ok, :2] += d[:-1][ok]
            shift = d[-1] if self.config.model == "velocity" else (
                d[:-1][ok].mean(axis=0) if ok.any() else np.zeros(2))  # fmt: skip
            box = np.asarray(tr.box_xyxy, float).reshape(4) + np.tile(shift, 2)
            out.append(dataclasses.replace(tr, keypoints=kp, box_xyxy=box))
        return dataclasses.replace(result, targets=tuple(out))


class PredictingSinks:
    """A sink that hands the sinks under it the predicted pose (the rows keep the measured one).

    Args:
        sinks: publishers, processors, the trigger sink.
        predictor: fed with every frame.
        clock: the run's frame clock (the capture time; ``auto``: capture -> now).
    """

    def __init__(self, sinks: Sequence[Sink], predictor: Predictor, clock: FrameClock) -> None:
        self.sinks, self.predictor, self.clock = sinks, predictor, clock

    def horizon_s(self) -> float:
        """How far ahead of its capture the frame in hand is predicted."""
        h = self.predictor.config.horizon_ms
        if h is not None:
            return h / 1000.0
        return max(0.0, self.clock.clock.monotonic() - self.clock.stamp.mono)

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        self.predictor.update(self.clock.stamp.mono, result)
        ahead = self.predictor.predict(result, self.horizon_s())
        for s in self.sinks:
            s.write(frame_index, frame, ahead)

    def close(self) -> None:
        error: BaseException | None = None
        for s in self.sinks:
            try:
                s.close()
            except Exception as e:  # noqa: BLE001 - re-raised once the rest are closed
                error = error or e
        if error is not None:
            raise error

    def abort(self) -> None:
        for s in self.sinks:
            s.abort()
