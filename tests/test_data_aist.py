"""AIST++ reader: names, tempi, the restricted unpickler, 60 -> 20 fps frames, splits."""
import pickle

import chex
import numpy as np
import pytest

from rd_jax import motion, skeleton
from rd_jax.data import aist
from rd_jax.data.aist import DataError
from unsafe_pickle import Exploit


def test_parse_sequence_name_fields():
    parsed = aist.parse_sequence_name("gBR_sBM_cAll_d04_mBR0_ch01")
    assert parsed == aist.SequenceName("BR", "sBM", "cAll", "d04", "mBR0", "ch01")
    assert aist.parse_sequence_name("/x/motions/gJB_sFM_c01_d27_mJB5_ch20.pkl").music_id == "mJB5"


def test_golden_names_parse_to_their_genre(golden):
    for name in golden["names"]:
        parsed = aist.parse_sequence_name(str(name))
        assert parsed.music_id[1:3] == parsed.genre


@pytest.mark.parametrize("bad", ["gXX_sBM_cAll_d04_mXX0_ch01", "gBR_sBM_cAll_d04_mQQ0_ch01", "hello"])
def test_bad_names_and_genres_raise(bad):
    with pytest.raises(DataError, match="XX|QQ|hello"):
        aist.parse_sequence_name(bad)


def test_genre_index_and_tempo_rule():
    assert [aist.genre_index(g) for g in aist.GENRES] == list(range(10))
    assert aist.genre_index("HO") == 5
    assert aist.music_tempo("mBR0") == 80 and aist.music_tempo("mJB5") == 130
    assert aist.music_tempo("mHO0") == 110 and aist.music_tempo("mHO5") == 135
    with pytest.raises(DataError, match="ZZ"):
        aist.genre_index("ZZ")


def test_malicious_pickle_is_refused_without_running_code(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"smpl_poses": Exploit(marker)}))
    with pytest.raises(DataError, match=r"evil\.pkl.*(posix|os)\.system"):
        aist.load_motion_pkl(path)
    assert not marker.exists()
    # the same payload really does run under the stock unpickler
    pickle.loads(path.read_bytes())
    assert marker.exists()


def test_builtins_eval_is_refused(tmp_path):
    path = tmp_path / "eval.pkl"
    path.write_bytes(b"cbuiltins\neval\n(S'1+1'\ntR.")
    with pytest.raises(DataError, match="builtins.eval"):
        aist.load_motion_pkl(path)


@pytest.mark.parametrize("protocol", [0, 2, 3, 4, 5])
def test_numpy_pickles_of_every_protocol_load(tmp_path, protocol):
    record = {"smpl_poses": np.arange(144, dtype=np.float32).reshape(2, 72),
              "smpl_scaling": np.array([93.0]), "smpl_loss": np.float32(0.5), "note": ["x", 1]}
    path = tmp_path / "m.pkl"
    path.write_bytes(pickle.dumps(record, protocol=protocol))
    loaded = aist.load_motion_pkl(path)
    np.testing.assert_array_equal(loaded["smpl_poses"], record["smpl_poses"])
    assert loaded["smpl_loss"] == np.float32(0.5) and loaded["note"] == ["x", 1]


def test_numpy1_style_pickle_loads(tmp_path):
    """AIST++ files were written by numpy 1.x, whose globals live in numpy.core."""
    data = pickle.dumps({"smpl_poses": np.ones((3, 72), np.float32)}, protocol=2)
    old = data.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    assert old != data
    path = tmp_path / "old.pkl"
    path.write_bytes(old)
    np.testing.assert_array_equal(aist.load_motion_pkl(path)["smpl_poses"], np.ones((3, 72)))


def test_write_stores_scaled_translation_and_read_divides(tmp_path):
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(10, 72)).astype(np.float32)
    trans = rng.normal(size=(10, 3)).astype(np.float32)
    path = tmp_path / "gBR_sBM_cAll_d01_mBR0_ch01.pkl"
    aist.write_motion_pkl(path, poses, trans, smpl_scaling=92.5)
    raw = aist.load_motion_pkl(path)
    np.testing.assert_allclose(raw["smpl_trans"], trans * 92.5, rtol=1e-6)
    np.testing.assert_allclose(raw["smpl_scaling"], [92.5])
    smpl = aist.read_smpl_motion(path)
    np.testing.assert_allclose(smpl.translation, trans, rtol=1e-5, atol=1e-6)
    assert smpl.fps == 60
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp files left behind


def test_motion_pkl_to_frames_decimates_and_divides_scaling(aist_tree):
    name = aist_tree.splits["train"][0]
    raw = aist.load_motion_pkl(aist_tree.motion_path(name))
    frames = aist.motion_pkl_to_frames(aist_tree.motion_path(name))
    n60 = len(raw["smpl_poses"])
    chex.assert_shape(frames, (-(-n60 // 3), motion.POSE_DIM))
    chex.assert_type(frames, np.float32)
    root, rotations, _ = motion.unpack_frames(frames)
    scaling = aist_tree.scaling[name]
    np.testing.assert_allclose(root, raw["smpl_trans"][::3] / scaling, rtol=1e-5, atol=1e-6)
    assert 0.8 < root[:, 1].mean() < 1.1  # the fixture's world height, not centimetres
    expected = skeleton.axis_angle_to_matrix(raw["smpl_poses"][::3].reshape(-1, 24, 3))
    np.testing.assert_allclose(rotations, expected, atol=1e-6)
    # the dict form gives the same result
    np.testing.assert_array_equal(aist.motion_pkl_to_frames(raw), frames)


def test_fps_entry_controls_decimation(tmp_path):
    poses = np.zeros((12, 72), np.float32)
    trans = np.arange(36, dtype=np.float32).reshape(12, 3)
    aist.write_motion_pkl(tmp_path / "a.pkl", poses, trans, fps=20)
    frames = aist.motion_pkl_to_frames(tmp_path / "a.pkl")
    np.testing.assert_allclose(frames[:, :3], trans, atol=1e-6)


@pytest.mark.parametrize("record, message", [
    ({"smpl_trans": np.zeros((4, 3))}, "missing key.*smpl_poses"),
    ({"smpl_poses": np.zeros((4, 70)), "smpl_trans": np.zeros((4, 3))}, r"smpl_poses.*\(4, 70\)"),
    ({"smpl_poses": np.zeros((4, 72)), "smpl_trans": np.zeros((5, 3))}, r"smpl_trans.*\(5, 3\)"),
    ({"smpl_poses": np.full((4, 72), np.nan), "smpl_trans": np.zeros((4, 3))}, "smpl_poses has NaN"),
    ({"smpl_poses": np.zeros((4, 72)), "smpl_trans": np.array([[0, 0, np.inf]] * 4)},
     "smpl_trans has NaN/inf"),
    ({"smpl_poses": np.zeros((4, 72)), "smpl_trans": np.zeros((4, 3)), "smpl_scaling": np.array([0.0])},
     "smpl_scaling"),
    ({"smpl_poses": np.zeros((0, 72)), "smpl_trans": np.zeros((0, 3))}, "N > 0"),
])
def test_malformed_motion_files_name_file_and_problem(tmp_path, record, message):
    path = tmp_path / "broken.pkl"
    path.write_bytes(pickle.dumps(record))
    with pytest.raises(DataError, match=f"broken.pkl: .*{message}"):
        aist.motion_pkl_to_frames(path)


def test_unreadable_and_missing_files(tmp_path):
    (tmp_path / "junk.pkl").write_bytes(b"\x00not a pickle at all")
    with pytest.raises(DataError, match="junk.pkl"):
        aist.load_motion_pkl(tmp_path / "junk.pkl")
    (tmp_path / "cut.pkl").write_bytes(pickle.dumps({"smpl_poses": np.zeros((50, 72))})[:200])
    with pytest.raises(DataError, match="cut.pkl: unreadable"):
        aist.load_motion_pkl(tmp_path / "cut.pkl")
    with pytest.raises(DataError, match="nothere.pkl: cannot read"):
        aist.load_motion_pkl(tmp_path / "nothere.pkl")
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(DataError, match="list.pkl: expected a dict"):
        aist.load_motion_pkl(tmp_path / "list.pkl")


def test_splits_and_ignore_list(aist_tree, tmp_path):
    assert aist.read_split(aist_tree.aist_dir, "val") == aist_tree.splits["val"]
    ignored = aist.read_ignore_list(aist_tree.aist_dir)
    assert ignored == set(aist_tree.ignored)  # trailing space stripped
    assignment = aist.read_splits(aist_tree.aist_dir)
    assert assignment[aist_tree.splits["test"][0]] == "test"
    # ignore list inside splits/ is accepted too
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "ignore_list.txt").write_text("gBR_sBM_cAll_d01_mBR0_ch01  \n\n")
    assert aist.read_ignore_list(tmp_path) == {"gBR_sBM_cAll_d01_mBR0_ch01"}
    assert aist.read_ignore_list(tmp_path / "nothing") == set()
    with pytest.raises(DataError, match="crossmodal_train.txt: cannot read"):
        aist.read_split(tmp_path, "train")
    with pytest.raises(DataError, match="motions: no such directory"):
        aist.list_motion_files(tmp_path)


def test_a_name_in_two_split_files_is_kept_in_the_last_with_a_warning_naming_it(tmp_path):
    (tmp_path / "splits").mkdir()
    for split, names in {"train": ["gBR_a", "gBR_b", "gBR_c"], "val": ["gBR_c", "gBR_e"],
                         "test": ["gBR_a", "gBR_c", "gBR_d"]}.items():
        (tmp_path / "splits" / f"crossmodal_{split}.txt").write_text("\n".join(names) + "\n")
    with pytest.warns(UserWarning) as caught:
        assignment = aist.read_splits(tmp_path)
    assert [str(warning.message) for warning in caught] == [
        f"2 sequences listed in more than one split file of {tmp_path / 'splits'}, each kept in the last: "
        "gBR_a (crossmodal_train.txt and crossmodal_test.txt: test); "
        "gBR_c (crossmodal_train.txt and crossmodal_val.txt and crossmodal_test.txt: test)"]
    assert assignment == {"gBR_a": "test", "gBR_b": "train", "gBR_c": "test", "gBR_e": "val", "gBR_d": "test"}


def test_find_music_file(aist_tree):
    assert aist.find_music_file(aist_tree.music_dir, "mBR0").name == "mBR0.wav"
    with pytest.raises(DataError, match="mKR2.wav: music file not found"):
        aist.find_music_file(aist_tree.music_dir, "mKR2")
