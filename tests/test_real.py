"""Real-data loader and task (jaxho.data.real): hand-built motions, pickles, the split, the real file."""

from __future__ import annotations

import importlib.util
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from jaxho.data import real

DATA_DIR = Path(__file__).parents[2] / "shared/data/dynamic_handover"


def data_path() -> Path | None:
    p = Path(os.environ.get("JAXHO_HANDOVER_DATA", DATA_DIR / "handovers_dev.npz"))
    return p if p.exists() else None


needs_data = pytest.mark.skipif(
    data_path() is None,
    reason="real handover data absent: set JAXHO_HANDOVER_DATA or put handovers_dev.npz in "
    "../shared/data/dynamic_handover/",
)


def hand_built_motion(t_close: int = 12, n: int = 21, seed: int = 0):
    """Giver and receiver (n, 34, 3) at 30 Hz: the giver's right hand (15) meets the receiver's left hand (8)
    at source frame ``t_close``; every other keypoint is far away."""
    rng = np.random.default_rng(seed)
    g = rng.normal(0.0, 0.1, (n, 34, 3)).astype(np.float32)
    r = (rng.normal(0.0, 0.1, (n, 34, 3)) + np.array([5.0, 0.0, 0.0])).astype(np.float32)
    s = np.arange(n, dtype=np.float64)
    meet = np.array([1.0, 0.5, 1.2])
    # giver hand 15 approaches the meeting point, receiver hand 8 as well; the gap is 0.1 + |t - t_close| * 0.05
    gap = 0.1 + 0.05 * np.abs(s - t_close)
    g[:, 15] = meet - np.stack([gap / 2, 0 * s, 0 * s], -1)
    r[:, 8] = meet + np.stack([gap / 2, 0 * s, 0 * s], -1)
    g[:, 8] = meet + np.array([0.0, 2.0, 0.0])  # giver's other hand: far
    r[:, 15] = meet + np.array([0.0, -2.0, 0.0])
    return g, r


def test_task_on_hand_built_motion():
    g, r = hand_built_motion(t_close=12)
    x, target, h, a, b = real.handover_from_motion(g, r)
    assert h == 6  # source frame 12 at 15 Hz
    assert (a, b) == (15, 8)
    np.testing.assert_allclose(target, 0.5 * (g[12, 15].astype(np.float64) + r[12, 8]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(target, [1.0, 0.5, 1.2], atol=1e-6)
    assert x.shape == (7, 12) and x.dtype == np.float32
    np.testing.assert_array_equal(x, g[0:13:2][:, [7, 8, 14, 15]].reshape(7, 12))


def test_task_odd_closest_frame_uses_the_kept_frames_only():
    g, r = hand_built_motion(t_close=13)  # frame 13 is dropped by the 2x subsampling; 12 and 14 tie
    _, target, h, _, _ = real.handover_from_motion(g, r)
    assert h == 6  # ties go to the first frame
    np.testing.assert_allclose(target, 0.5 * (g[12, 15].astype(np.float64) + r[12, 8]), atol=1e-12)


def test_task_picks_the_closest_of_four_pairs():
    g, r = hand_built_motion(t_close=8)
    g[:, 8], r[:, 15] = g[:, 15] + [0, 0, 0.03], r[:, 8] + [0, 0, 0.03]  # pair (8, 15) is as close as (15, 8)
    r[:, 15] -= [0.01, 0, 0]  # ... and now slightly closer
    _, target, h, a, b = real.handover_from_motion(g, r)
    assert (h, a, b) == (4, 8, 15)
    np.testing.assert_allclose(target, 0.5 * (g[8, 8].astype(np.float64) + r[8, 15]), atol=1e-12)


def test_task_validation():
    g, r = hand_built_motion()
    with pytest.raises(ValueError, match="receiver"):
        real.handover_from_motion(g, r[:-1])
    with pytest.raises(ValueError, match="giver"):
        real.handover_from_motion(g[:, :10], r[:, :10])


def test_prefix_length():
    assert real.prefix_length(0.2, 1) == 1
    assert real.prefix_length(0.2, 4) == 1
    assert real.prefix_length(0.2, 15) == 3
    assert real.prefix_length(0.2, 16) == 4
    assert real.prefix_length(1.0, 38) == 38
    assert real.prefix_length(0.6, 10) == 6
    with pytest.raises(ValueError, match="f"):
        real.prefix_length(1.5, 10)


def _motion_dict(seed: int, t: int = 9):
    rng = np.random.default_rng(seed)
    return {
        "pose_giver": rng.normal(size=(t, 34, 3)).astype(np.float32),
        "pose_receiver": rng.normal(size=(t, 34, 3)).astype(np.float32),
        "pose_object": rng.normal(size=(t, 3)).astype(np.float32),
        "quat_object": rng.normal(size=(t, 4)).astype(np.float32),
    }


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_pickle_folder_matches_npz(tmp_path, protocol):
    folder = tmp_path / "whole_motions"
    folder.mkdir()
    dicts = [_motion_dict(i, t=9 + i) for i in range(3)]
    for i, d in enumerate(dicts):
        with open(folder / f"motion_normal_{[0, 2, 10][i]}.pkl", "wb") as fh:
            pickle.dump(d, fh, protocol=protocol)
    m = real.load_motions(folder)
    assert m.names == ("motion_normal_0", "motion_normal_2", "motion_normal_10")  # natural order
    off = np.cumsum([0] + [len(d["pose_giver"]) for d in dicts])
    cat = lambda k: np.concatenate([d[k] for d in dicts])  # noqa: E731
    npz = tmp_path / "h.npz"
    np.savez(npz, giver=cat("pose_giver"), receiver=cat("pose_receiver"), object_pos=cat("pose_object"),
             object_quat=cat("quat_object"), offsets=off, names=np.array(m.names), rate_hz=np.float32(30))
    m2 = real.load_motions(npz)
    assert m2.names == m.names
    for a, b in zip(m.giver + m.receiver + m.object_quat, m2.giver + m2.receiver + m2.object_quat):
        np.testing.assert_array_equal(a, b)
    t1, t2 = real.make_task(m), real.make_task(m2)
    np.testing.assert_array_equal(t1.targets, t2.targets)


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_restricted_unpickler_refuses_code(tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps({"pose_giver": _Evil(marker)})
    with pytest.raises(real.UnsafePickleError, match="system"):
        real.safe_loads_pickle(payload)
    folder = tmp_path / "whole_motions"
    folder.mkdir()
    (folder / "motion_normal_0.pkl").write_bytes(payload)
    with pytest.raises(real.UnsafePickleError):
        real.load_motions(folder)
    with pytest.raises(real.UnsafePickleError, match="builtins.eval"):
        real.safe_loads_pickle(b"cbuiltins\neval\n(S'1+1'\ntR.")
    assert not marker.exists()


def test_bad_pickle_content(tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()
    (folder / "a.pkl").write_bytes(pickle.dumps({"pose_giver": np.zeros((3, 34, 3))}))
    with pytest.raises(ValueError, match="missing keys"):
        real.load_motions(folder)
    with pytest.raises(ValueError, match="path"):
        real.load_motions(tmp_path / "nope.npz")
    z = np.zeros((3, 34, 3))
    (folder / "a.pkl").write_bytes(pickle.dumps({"pose_giver": z.astype(complex), "pose_receiver": z,
                                                "pose_object": z[:, 0], "quat_object": np.zeros((3, 4))}))
    with pytest.raises(ValueError, match="complex"):  # the cast would drop the imaginary part, silently
        real.load_motions(folder)


def test_damaged_files_name_the_file(tmp_path):
    """Truncated, empty, foreign or hostile inputs: a ValueError naming the file, never a raw unpickling or zip
    error (the CLIs turn ValueErrors into exit code 2 with the message)."""
    n = 6
    g = np.zeros((n, 34, 3), np.float32)
    good = {"pose_giver": g, "pose_receiver": g + 0.5, "pose_object": g[:, 0], "quat_object": np.zeros((n, 4))}
    blob = pickle.dumps(good)
    for name, data, match in (("trunc", blob[: len(blob) // 2], "not a readable motion pickle"),
                              ("empty", b"", "not a readable motion pickle"),
                              ("text", b"hello, not a pickle", "not a readable motion pickle"),
                              ("strings", pickle.dumps(dict(good, pose_object=[["a", "b", "c"]] * n)), "numeric")):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "m_0.pkl").write_bytes(data)
        with pytest.raises(ValueError, match=match) as e:
            real.load_motions(folder)
        assert "m_0.pkl" in str(e.value)

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    folder = tmp_path / "evil"
    folder.mkdir()
    (folder / "m_0.pkl").write_bytes(pickle.dumps({"pose_giver": Evil()}))
    with pytest.raises(ValueError, match="m_0.pkl.*refusing") as e:  # an UnsafePickleError is a ValueError too
        real.load_motions(folder)
    assert isinstance(e.value, real.UnsafePickleError)
    arrays = dict(giver=np.zeros((n, 34, 3), np.float32), receiver=np.ones((n, 34, 3), np.float32),
                  object_pos=np.zeros((n, 3)), object_quat=np.zeros((n, 4)), offsets=np.array([0, n]),
                  names=np.array(["m_0"]))
    np.savez(tmp_path / "ok.npz", **arrays)
    raw = (tmp_path / "ok.npz").read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "junk.npz").write_bytes(b"\x93NUMPY junk")
    np.save(tmp_path / "one.npy", np.zeros(3))
    (tmp_path / "one.npy").rename(tmp_path / "one.npz")
    for f in ("trunc.npz", "junk.npz", "one.npz"):
        with pytest.raises(ValueError, match=f"cannot read .*{f}"):
            real.load_motions(tmp_path / f)
    arrays["giver"][:, [8, 15]] = np.nan  # no finite hand in any frame: the message names the motion
    np.savez(tmp_path / "nohands.npz", **arrays)
    with pytest.raises(ValueError, match="motion m_0: giver/receiver: no frame"):
        real.load_task(tmp_path / "nohands.npz")


def test_split_is_deterministic_and_order_free():
    names = [f"motion_normal_{i}" for i in range(800)]
    tr, va = real.split_indices(names)
    assert len(set(tr) | set(va)) == 800 and not set(tr) & set(va)
    assert 0.15 < len(va) / 800 < 0.25
    rev = names[::-1]
    _, va_rev = real.split_indices(rev)
    assert {rev[i] for i in va_rev} == {names[i] for i in va}


def test_subset_takes_indices_or_a_boolean_mask(tmp_path):
    """HandoverTask.subset: integer indices in their order, or a boolean mask of the task's length (a mask was
    read as indices 0 and 1); anything else is refused by name."""
    folder = tmp_path / "m"
    folder.mkdir()
    for i in range(3):
        (folder / f"motion_normal_{i}.pkl").write_bytes(pickle.dumps(_motion_dict(i, t=9 + i)))
    hand_task = real.make_task(real.load_motions(folder))
    n = len(hand_task)
    mask = np.zeros(n, bool)
    mask[-1] = True
    assert hand_task.subset(mask).names == (hand_task.names[-1],)
    assert hand_task.subset([n - 1, 0]).names == (hand_task.names[-1], hand_task.names[0])
    assert len(hand_task.subset([])) == 0
    for bad in (np.array([0.5]), mask[:-1] if n > 1 else np.zeros(2, bool)):
        with pytest.raises(ValueError, match="idx"):
            hand_task.subset(bad)


def test_most_moved_hand():
    x = np.zeros((3, 12))
    x[:, 9:12] = [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]]
    x[:, 3:6] = 0.05
    np.testing.assert_allclose(real.most_moved_hand(x), [0.2, 0, 0])


@needs_data
def test_matches_reference_task_on_the_real_file():
    spec = importlib.util.spec_from_file_location("reference_task", DATA_DIR / "reference_task.py")
    if spec is None or not (DATA_DIR / "reference_task.py").exists():
        pytest.skip("reference_task.py absent beside the data")
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)
    path = data_path()
    task = real.load_task(path)
    ms = list(ref.motions(str(path)))
    assert len(ms) == len(task) == 800
    for i, (name, x, target) in enumerate(ms):
        assert name == task.names[i]
        np.testing.assert_array_equal(x, task.inputs[i])
        np.testing.assert_array_equal(target, task.targets[i])
        for f in ref.FRACTIONS:
            assert ref.prefix_len(f, len(x)) == real.prefix_length(f, len(x))
    res = real.evaluate(task, real.most_moved_hand)
    np.testing.assert_allclose(np.round(np.array(res["mean"]) * 100, 1), [54.1, 43.6, 35.1, 25.3, 10.0])
    mean_pt = task.targets.mean(0)
    res = real.evaluate(task, lambda x: mean_pt)
    np.testing.assert_allclose(np.round(np.array(res["mean"]) * 100, 1), [18.1] * 5)
