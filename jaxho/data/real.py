"""Real human-to-human handovers (the public Dynamic Handover Dataset) and the real-data handover task.

Sources (never shipped with the package; the caller passes a path):

* ``handovers_dev.npz``: all motions concatenated, split by ``offsets`` (format in the data README);
* the original repository's ``data/whole_motions/`` folder of pickles, each a dict with keys ``pose_giver``,
  ``pose_receiver`` (T, 34, 3), ``pose_object`` (T, 3), ``quat_object`` (T, 4). Pickles are read with a
  restricted unpickler that rebuilds numpy arrays and plain containers only (:func:`safe_load_pickle`).

The task (exactly the data README's definition, which an outside scorer uses):

1. keep every 2nd frame (30 Hz -> 15 Hz);
2. the handover frame ``h`` is the frame where the nearest giver-hand / receiver-hand pair (hand keypoints
   8 and 15 of each person) is closest; ties go to the first frame and to the first pair in the order
   (8, 8), (8, 15), (15, 8), (15, 15) (giver hand major);
3. the handover point is that pair's midpoint at frame ``h``;
4. the input is the giver's keypoints 7, 8, 14, 15 (wrist, hand, wrist, hand), a 12-vector a frame, for frames
   ``0..h``;
5. a prediction made after the first ``max(1, ceil(f * (h + 1)))`` frames is scored by its Euclidean distance
   to the handover point, for f in 20, 40, 60, 80, 100 %.

Everything here is NumPy preprocessing in float64 (the arrays are float32 on disk), done once before any jit.
"""

from __future__ import annotations

import hashlib
import io
import math
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from jaxho._checks import read_npz

SOURCE_RATE_HZ = 30.0
STRIDE = 2  # 30 Hz -> 15 Hz
TASK_RATE_HZ = SOURCE_RATE_HZ / STRIDE
HAND_KEYPOINTS = (8, 15)  # BODY_34 hands of both arms
INPUT_KEYPOINTS = (7, 8, 14, 15)  # wrist, hand, wrist, hand
N_KEYPOINTS = 34
INPUT_DIM = 3 * len(INPUT_KEYPOINTS)  # 12
FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
PICKLE_KEYS = ("pose_giver", "pose_receiver", "pose_object", "quat_object")
DEFAULT_SPLIT_SALT = "jaxho-real-split-v1"
DEFAULT_VAL_FRACTION = 0.2


# --------------------------------------------------------------------------------------------- containers


@dataclass(frozen=True)
class Motions:
    """Raw motions at the source rate (30 Hz), one entry per motion.

    giver[i], receiver[i]: (T_i, 34, 3) keypoints, metres, world frame, z up.
    object_pos[i]: (T_i, 3); object_quat[i]: (T_i, 4) as stored by the source.
    """

    names: tuple[str, ...]
    giver: tuple[np.ndarray, ...]
    receiver: tuple[np.ndarray, ...]
    object_pos: tuple[np.ndarray, ...]
    object_quat: tuple[np.ndarray, ...]
    rate_hz: float = SOURCE_RATE_HZ

    def __len__(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class HandoverTask:
    """The real-data handover task for M motions (15 Hz).

    inputs[i]: (h_i + 1, 12) float32 giver keypoints 7, 8, 14, 15 for frames 0..h_i.
    targets: (M, 3) float64 handover points. handover_frame: (M,) int h_i (15 Hz frames).
    giver_hand, receiver_hand: (M,) int keypoint (8 or 15) of the closest pair.
    """

    names: tuple[str, ...]
    inputs: tuple[np.ndarray, ...]
    targets: np.ndarray
    handover_frame: np.ndarray
    giver_hand: np.ndarray
    receiver_hand: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    def subset(self, idx: Sequence[int] | np.ndarray) -> "HandoverTask":
        """The task restricted to motions ``idx`` (integer indices, in that order; or a boolean mask (n,))."""
        a = np.asarray(idx)
        if a.dtype == bool:
            if a.shape != (len(self),):
                raise ValueError(f"idx: a boolean mask must have shape ({len(self)},), got {a.shape}")
            a = np.flatnonzero(a)
        elif a.size and a.dtype.kind not in "iu":
            raise ValueError(f"idx must hold integer motion indices or be a boolean mask, got dtype {a.dtype}")
        idx = [int(i) for i in a.reshape(-1)]
        return HandoverTask(
            names=tuple(self.names[i] for i in idx),
            inputs=tuple(self.inputs[i] for i in idx),
            targets=self.targets[idx],
            handover_frame=self.handover_frame[idx],
            giver_hand=self.giver_hand[idx],
            receiver_hand=self.receiver_hand[idx],
        )


# --------------------------------------------------------------------------------------------- pickles


class UnsafePickleError(pickle.UnpicklingError, ValueError):
    """A pickle asked for a global that is not a numpy array building block."""


# (module, name) pairs a pickled dict of numpy arrays needs; nothing here runs code beyond building arrays.
_ALLOWED_GLOBALS = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("_codecs", "encode"),  # protocol-2 pickles carry array bytes as latin-1 text
        ("builtins", "dict"),
        ("builtins", "list"),
        ("builtins", "tuple"),
        ("collections", "OrderedDict"),
    }
)


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):  # noqa: D401 - pickle API
        if (module, name) not in _ALLOWED_GLOBALS:
            raise UnsafePickleError(
                f"refusing to unpickle global {module}.{name}: only numpy arrays, dtypes and plain "
                "containers are allowed in handover motion files"
            )
        return super().find_class(module, name)

    def persistent_load(self, pid):
        raise UnsafePickleError("refusing persistent ids in a handover motion file")


def safe_loads_pickle(data: bytes):
    """Unpickle ``data`` allowing only numpy arrays/dtypes and dict/list/tuple; raise UnsafePickleError else."""
    return _NumpyOnlyUnpickler(io.BytesIO(data)).load()


def safe_load_pickle(path: str | Path):
    """Read one pickle file with the restricted unpickler (never plain ``pickle.load``)."""
    path = Path(path)
    with open(path, "rb") as fh:
        return _NumpyOnlyUnpickler(fh).load()


def _motion_from_dict(d, where: str):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a dict with keys {PICKLE_KEYS}, got {type(d).__name__}")
    missing = [k for k in PICKLE_KEYS if k not in d]
    if missing:
        raise ValueError(f"{where}: missing keys {missing}")
    for k in PICKLE_KEYS:  # complex values would lose their imaginary part in the cast, silently
        if np.iscomplexobj(d[k]):
            raise ValueError(f"{where}: arrays must be numeric (real), {k} is complex")
    try:
        g, r, op, oq = (np.asarray(d[k], dtype=np.float32) for k in PICKLE_KEYS)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: arrays must be numeric ({e})") from e
    _check_motion(g, r, op, oq, where)
    return g, r, op, oq


def _check_motion(g, r, op, oq, where: str):
    t = g.shape[0] if g.ndim else 0
    if g.shape != (t, N_KEYPOINTS, 3) or t == 0:
        raise ValueError(f"{where}: pose_giver must be (T, {N_KEYPOINTS}, 3) with T >= 1, got {g.shape}")
    if r.shape != (t, N_KEYPOINTS, 3):
        raise ValueError(f"{where}: pose_receiver must be ({t}, {N_KEYPOINTS}, 3), got {r.shape}")
    if op.shape != (t, 3):
        raise ValueError(f"{where}: pose_object must be ({t}, 3), got {op.shape}")
    if oq.shape != (t, 4):
        raise ValueError(f"{where}: quat_object must be ({t}, 4), got {oq.shape}")


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.stem)]


# --------------------------------------------------------------------------------------------- loading


def load_motions(path: str | Path) -> Motions:
    """Load raw motions from ``handovers_dev.npz`` or a folder of ``*.pkl`` motion files.

    A folder is read in natural name order (motion_normal_2 before motion_normal_10); names are the file stems.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"path: {path} does not exist (pass handovers_dev.npz or a whole_motions/ folder)")
    if path.is_dir():
        files = sorted(path.glob("*.pkl"), key=_natural_key)
        if not files:
            npz = sorted(f.name for f in path.glob("*.npz"))
            hint = f" (it holds {', '.join(npz)}: pass that file)" if npz else ""
            raise ValueError(f"path: no *.pkl files in folder {path}{hint}")
        cols = [[], [], [], []]
        for f in files:
            try:
                d = safe_load_pickle(f)
            except UnsafePickleError as e:
                raise UnsafePickleError(f"{f}: {e}") from e
            except (pickle.UnpicklingError, EOFError, OSError, ValueError, TypeError, AttributeError,
                    IndexError, KeyError, ImportError) as e:  # what a damaged or foreign pickle raises
                raise ValueError(f"{f}: not a readable motion pickle ({type(e).__name__}: {e})") from e
            for c, a in zip(cols, _motion_from_dict(d, str(f))):
                c.append(a)
        return Motions(tuple(f.stem for f in files), *(tuple(c) for c in cols), rate_hz=SOURCE_RATE_HZ)
    if path.suffix != ".npz":
        raise ValueError(f"path: expected a .npz file or a folder of .pkl files, got {path}")
    needed = ("giver", "receiver", "object_pos", "object_quat", "offsets", "names")
    arrays = read_npz(path, "path")
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise ValueError(f"path: {path} lacks arrays {missing}")
    off = np.asarray(arrays["offsets"], dtype=np.int64)
    names = tuple(str(n) for n in arrays["names"])
    giver, receiver = arrays["giver"], arrays["receiver"]
    opos, oquat = arrays["object_pos"], arrays["object_quat"]
    rate = float(arrays["rate_hz"]) if "rate_hz" in arrays else SOURCE_RATE_HZ
    if off.ndim != 1 or len(off) != len(names) + 1 or off[0] != 0 or off[-1] != len(giver) or np.any(np.diff(off) < 1):
        raise ValueError(f"path: {path} has inconsistent offsets/names")
    cols = [[], [], [], []]
    for i in range(len(names)):
        s = slice(off[i], off[i + 1])
        parts = (giver[s], receiver[s], opos[s], oquat[s])
        _check_motion(*parts, f"{path}[{names[i]}]")
        for c, a in zip(cols, parts):
            c.append(np.asarray(a, dtype=np.float32))
    return Motions(names, *(tuple(c) for c in cols), rate_hz=rate)


# --------------------------------------------------------------------------------------------- the task


def handover_from_motion(giver: np.ndarray, receiver: np.ndarray, stride: int = STRIDE):
    """The task for one motion at the source rate.

    giver, receiver: (T, 34, 3). Returns (x (h+1, 12) float32, target (3,) float64, h, giver_kp, receiver_kp),
    where h counts frames after subsampling by ``stride``. Frames whose hands are not finite never become h.
    """
    giver = np.asarray(giver)
    receiver = np.asarray(receiver)
    if giver.ndim != 3 or giver.shape[1:] != (N_KEYPOINTS, 3) or giver.shape[0] < 1:
        raise ValueError(f"giver must be (T, {N_KEYPOINTS}, 3), got {giver.shape}")
    if receiver.shape != giver.shape:
        raise ValueError(f"receiver must have the giver's shape {giver.shape}, got {receiver.shape}")
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be a positive integer, got {stride}")
    g = giver[::stride].astype(np.float64)
    r = receiver[::stride].astype(np.float64)
    hands = list(HAND_KEYPOINTS)
    # (T, 2, 2): giver hand a (major) against receiver hand b.
    dist = np.linalg.norm(g[:, hands, None, :] - r[:, None, hands, :], axis=-1)
    pair = dist.reshape(len(g), len(hands) ** 2)
    closest = np.where(np.isfinite(pair), pair, np.inf).min(-1)
    if not np.isfinite(closest).any():
        raise ValueError("giver/receiver: no frame has finite hand keypoints")
    h = int(np.argmin(closest))
    k = int(np.argmin(np.where(np.isfinite(pair[h]), pair[h], np.inf)))
    a, b = hands[k // len(hands)], hands[k % len(hands)]
    target = 0.5 * (g[h, a] + r[h, b])
    x = giver[::stride][: h + 1, list(INPUT_KEYPOINTS)].reshape(h + 1, INPUT_DIM).astype(np.float32)
    return x, target, h, a, b


def make_task(motions: Motions, stride: int = STRIDE) -> HandoverTask:
    """The real-data handover task of every motion."""
    xs, ts, hs, gs, rs = [], [], [], [], []
    for name, g, r in zip(motions.names, motions.giver, motions.receiver):
        try:
            x, t, h, a, b = handover_from_motion(g, r, stride)
        except ValueError as e:
            raise ValueError(f"motion {name}: {e}") from e
        xs.append(x)
        ts.append(t)
        hs.append(h)
        gs.append(a)
        rs.append(b)
    return HandoverTask(
        names=tuple(motions.names),
        inputs=tuple(xs),
        targets=np.asarray(ts, dtype=np.float64).reshape(-1, 3),
        handover_frame=np.asarray(hs, dtype=np.int64),
        giver_hand=np.asarray(gs, dtype=np.int64),
        receiver_hand=np.asarray(rs, dtype=np.int64),
    )


def load_task(path: str | Path) -> HandoverTask:
    """``make_task(load_motions(path))``."""
    return make_task(load_motions(path))


def prefix_length(f: float, n: int) -> int:
    """Frames seen at share ``f`` of an ``n``-frame input: max(1, ceil(f * n)), in float64 like the scorer.

    (For f in 20..100 % and n < 100 no float64 product lands just above an integer, so this is exact.)
    """
    if not (0.0 <= f <= 1.0):
        raise ValueError(f"f must lie in [0, 1], got {f}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return max(1, int(math.ceil(float(f) * int(n))))


# --------------------------------------------------------------------------------------------- split


def split_indices(
    names: Sequence[str], val_fraction: float = DEFAULT_VAL_FRACTION, salt: str = DEFAULT_SPLIT_SALT
) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic train/validation split by hashing each motion name (independent of order and count).

    Returns (train_idx, val_idx), sorted int arrays. A motion is in validation when the first 8 bytes of
    sha256(salt + name), read as a fraction of 2^64, fall below ``val_fraction``.
    """
    if not (0.0 < val_fraction < 1.0):
        raise ValueError(f"val_fraction must lie in (0, 1), got {val_fraction}")
    u = np.array(
        [int.from_bytes(hashlib.sha256((salt + str(n)).encode()).digest()[:8], "big") / 2.0**64 for n in names]
    )
    val = u < val_fraction
    return np.flatnonzero(~val), np.flatnonzero(val)


# --------------------------------------------------------------------------------------------- baselines, scoring


def most_moved_hand(prefix: np.ndarray) -> np.ndarray:
    """Baseline: where the giver's hand (keypoint 8 or 15) that has moved most since frame 0 is now.

    prefix: (n, 12) -> (3,).
    """
    prefix = np.asarray(prefix, dtype=np.float64)
    if prefix.ndim != 2 or prefix.shape[1] != INPUT_DIM or len(prefix) < 1:
        raise ValueError(f"prefix must be (n, {INPUT_DIM}) with n >= 1, got {prefix.shape}")
    hands = prefix[:, [3, 4, 5, 9, 10, 11]].reshape(-1, 2, 3)
    moved = np.linalg.norm(hands[-1] - hands[0], axis=-1)
    return hands[-1, int(np.argmax(moved))]


def evaluate(
    task: HandoverTask, predict: Callable[[np.ndarray], np.ndarray], fractions: Sequence[float] = FRACTIONS
) -> dict:
    """Errors of ``predict`` (prefix (n, 12) -> (3,)) by share of observed motion.

    Returns {"errors": (len(fractions), M) metres, "mean": [...], "median": [...], "fractions": [...]}.
    """
    errs = np.zeros((len(fractions), len(task)))
    for i, (x, t) in enumerate(zip(task.inputs, task.targets)):
        for j, f in enumerate(fractions):
            p = np.asarray(predict(x[: prefix_length(f, len(x))]), dtype=np.float64)
            errs[j, i] = float(np.linalg.norm(p - t))
    return {
        "fractions": [float(f) for f in fractions],
        "errors": errs,
        "mean": errs.mean(1).tolist(),
        "median": np.median(errs, 1).tolist(),
    }
