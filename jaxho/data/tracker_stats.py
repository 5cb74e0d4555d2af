"""Measure a body tracker the way ``shared/data/sensor_noise.md`` measures real ones (NumPy, not jitted).

Use it to compare :mod:`jaxho.data.sensor` with a tracker of your own: record the tracker's wrists and hands next
to a reference (or simulate clean paths and track them), then compare :func:`jitter_by_speed` and
:func:`event_stats` with the tracker's figures.

* **Jitter**: raw position minus a Savitzky–Golay fit over 13 frames (quadratic), 3-D = √(σx² + σy² + σz²),
  in cm, per speed class of the keypoint's own speed averaged over 0.5 s: still < 2, slow 2–10, mid 10–50,
  fast ≥ 50 cm/s (:data:`SPEED_CLASSES`).
* **Events** (glitches, dropouts): share of frames, events per 1,000 frames and their length range.
* **Gate speed**: the speed the controller's gate sees (:class:`jaxho.control.ControllerConfig`'s
  ``speed_gate``, ``speed_smoothing``). A gate below the tracker's rest noise keeps re-opening after the hands
  stop. Record the tracker watching a person at rest and take :func:`suggest_speed_gate` as
  ``ControllerConfig.speed_reopen`` (the level a gate closed on resting hands must exceed to re-open; measured
  in BENCHMARKS.md "Tracker models" to cost less than raising ``speed_gate`` itself).
"""

from __future__ import annotations

import numpy as np

from jaxho._checks import finite_at_least, is_number

__all__ = ["SPEED_CLASSES", "sg_residual", "smoothed_speed", "jitter_by_speed", "event_stats", "gate_speed",
           "suggest_speed_gate"]

#: Speed classes of sensor_noise.md, m/s: name → [low, high).
SPEED_CLASSES = {"still": (0.0, 0.02), "slow": (0.02, 0.10), "mid": (0.10, 0.50), "fast": (0.50, np.inf)}


def sg_residual(x: np.ndarray, window: int = 13, order: int = 2) -> np.ndarray:
    """x (..., T, d) minus its Savitzky–Golay fit (centred ``window`` frames, polynomial ``order``).

    Returns the valid part, (..., T − window + 1, d): frame i of the result is frame i + window // 2 of x.
    """
    x = np.asarray(x, np.float64)
    if window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer >= 3, got {window!r}")
    if not 0 <= order < window:
        raise ValueError(f"order must be in [0, window), got {order!r}")
    if x.ndim < 2 or x.shape[-2] < window:
        raise ValueError(f"x must have shape (..., T >= {window}, d), got {x.shape}")
    half = window // 2
    A = np.vander(np.arange(-half, half + 1), order + 1, increasing=True).astype(np.float64)
    c = np.linalg.pinv(A)[0]  # weights of the fitted value at the window centre
    T = x.shape[-2]
    smooth = sum(c[i] * x[..., i:T - window + 1 + i, :] for i in range(window))
    return x[..., half:T - half, :] - smooth


def smoothed_speed(clean: np.ndarray, rate_hz: float, average_s: float = 0.5) -> np.ndarray:
    """Speed (m/s) of keypoint paths ``clean`` (n, T, k, 3), central differences, moving average over
    ``average_s`` seconds (the classes' speed); (n, T, k)."""
    clean = np.asarray(clean, np.float64)
    if clean.ndim != 4 or clean.shape[-1] != 3 or clean.shape[1] < 2:
        raise ValueError(f"clean must have shape (n, T >= 2, k, 3), got {clean.shape}")
    rate_hz = finite_at_least("rate_hz", rate_hz, 0.0, strict=True)
    average_s = finite_at_least("average_s", average_s, 0.0, strict=True)
    speed = np.linalg.norm(np.gradient(clean, 1.0 / rate_hz, axis=1), axis=-1)
    width = min(max(1, round(average_s * rate_hz)), clean.shape[1])
    kernel = np.ones(width)
    # the mean over the frames of the window that exist (a zero-padded average reads low at the ends)
    count = np.convolve(np.ones(clean.shape[1]), kernel, mode="same")
    return np.apply_along_axis(lambda a: np.convolve(a, kernel, mode="same"), 1, speed) / count[:, None]


def jitter_by_speed(clean: np.ndarray, tracked: np.ndarray, rate_hz: float = 30.0, window: int = 13,
                    min_frames: int = 50) -> dict[str, list[float | None]]:
    """3-D jitter in cm per speed class and keypoint.

    Args:
      clean: (n, T, k, 3) reference paths of k keypoints (their speed sets the class), metres.
      tracked: (n, T, k, 3) the tracker's output for them (NaN frames are left out).
      rate_hz: the tracker's frame rate.
      window: Savitzky–Golay window (frames).
      min_frames: a class with fewer frames for a keypoint gives None.

    Returns:
      {class name: [jitter of keypoint 0, ..., k − 1]} in cm.
    """
    clean, tracked = np.asarray(clean, np.float64), np.asarray(tracked, np.float64)
    if tracked.shape != clean.shape:
        raise ValueError(f"tracked must have the shape of clean {clean.shape}, got {tracked.shape}")
    res = sg_residual(tracked.reshape(*tracked.shape[:2], -1), window).reshape(tracked.shape[0], -1,
                                                                               *tracked.shape[2:])
    half = window // 2
    speed = smoothed_speed(clean, rate_hz)[:, half:clean.shape[1] - half]
    ok = np.all(np.isfinite(res), axis=-1)
    out: dict[str, list[float | None]] = {}
    for name, (lo, hi) in SPEED_CLASSES.items():
        row = []
        for j in range(clean.shape[2]):
            sel = (speed[:, :, j] >= lo) & (speed[:, :, j] < hi) & ok[:, :, j]
            r = res[:, :, j][sel]
            row.append(float(np.sqrt(np.sum(np.mean(r**2, axis=0))) * 100) if len(r) >= min_frames else None)
        out[name] = row
    return out


def event_stats(active: np.ndarray) -> dict[str, float]:
    """Glitch or dropout statistics of one keypoint's event flags ``active`` (n, T) or (T,) bool.

    Returns share of frames (%), events per 1,000 frames, and the shortest, mean and longest event (frames);
    events touching the ends of a recording count with the length seen.
    """
    a = np.atleast_2d(np.asarray(active, bool))
    if a.ndim != 2 or a.shape[1] == 0 or a.shape[0] == 0:
        raise ValueError(f"active must have shape (T,) or (n >= 1, T) with T >= 1, got {np.shape(active)}")
    padded = np.pad(a.astype(np.int8), ((0, 0), (1, 1)))
    d = np.diff(padded, axis=1)
    starts, ends = np.nonzero(d == 1), np.nonzero(d == -1)
    lengths = ends[1] - starts[1]  # np.nonzero is row-major: starts and ends pair up
    n_frames = a.size
    return {"percent_frames": 100.0 * a.sum() / n_frames, "events_per_1000": 1000.0 * len(lengths) / n_frames,
            "min_length": float(lengths.min()) if len(lengths) else 0.0,
            "mean_length": float(lengths.mean()) if len(lengths) else 0.0,
            "max_length": float(lengths.max()) if len(lengths) else 0.0}


def gate_speed(landmarks: np.ndarray, smoothing: float = 0.6, sensor_dt: float = 1.0 / 15.0) -> np.ndarray:
    """The controller's gate speed (m/s) after each sample of a recording ``landmarks`` (T, 12) at the controller's
    sample period ``sensor_dt`` (:data:`jaxho.data.sensor.LANDMARK_ORDER`), as ``jaxho.control`` computes it: both
    hand points low-passed with factor ``smoothing`` (``ControllerConfig.speed_smoothing``), the mean of the two
    hands' displacement per sample over ``sensor_dt``; (T,). A sample with any NaN is skipped (the low-pass holds,
    the speed repeats); 0 until the second finite sample."""
    x = np.asarray(landmarks, np.float64)
    if x.ndim != 2 or x.shape[1] != 12 or x.shape[0] < 2:
        raise ValueError(f"landmarks must have shape (T >= 2, 12), got {x.shape}")
    if not (is_number(smoothing) and 0 <= smoothing < 1):
        raise ValueError(f"smoothing must be in [0, 1), got {smoothing!r}")
    finite_at_least("sensor_dt", sensor_dt, 0.0, strict=True)
    hands = x[:, [3, 4, 5, 9, 10, 11]]
    valid = np.all(np.isfinite(x), axis=1)
    out = np.zeros(len(x))
    ema, speed = None, 0.0
    for i in range(len(x)):
        if valid[i]:
            if ema is None:
                ema = hands[i]
            else:
                new = smoothing * ema + (1 - smoothing) * hands[i]
                speed = float(np.linalg.norm((new - ema).reshape(2, 3), axis=-1).mean() / sensor_dt)
                ema = new
        out[i] = speed
    return out


def suggest_speed_gate(rest_landmarks: np.ndarray, smoothing: float = 0.6, sensor_dt: float = 1.0 / 15.0,
                       quantile: float = 0.999, margin: float = 1.2) -> float:
    """A gate level (m/s) above a tracker's rest noise, for ``ControllerConfig.speed_reopen`` (or ``speed_gate``):
    ``margin`` × the ``quantile`` of the gate speed
    (:func:`gate_speed`) on ``rest_landmarks`` (T, 12), a recording of a person holding still (a few hundred
    samples or more), and never below 0.02 m/s (the handover paper's gate)."""
    if not (is_number(quantile) and 0 <= quantile <= 1):
        raise ValueError(f"quantile must be in [0, 1], got {quantile!r}")
    finite_at_least("margin", margin, 0.0, strict=True)
    valid = np.all(np.isfinite(np.asarray(rest_landmarks, np.float64)), axis=-1)
    speed = gate_speed(rest_landmarks, smoothing, sensor_dt)[1:][valid[1:]]
    if valid.sum() < 2:
        raise ValueError("rest_landmarks: fewer than two finite samples")
    return max(0.02, float(margin * np.quantile(speed, quantile)))
