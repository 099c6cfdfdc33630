"""Real-data adapters: every file in ../shared/data loads; the shipped CMU subset equals a fresh conversion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchmotion.data import DataFileNotFoundError
from torchmotion.datasets import SUBSET_CHANNELS, cmu_mocap6, cmu_mocap6_10fps, opencap_expert1, opencap_label
from torchmotion.datasets.cmu import SUBSET_PATH
from torchmotion.datasets.make_cmu_subset import convert


@pytest.fixture(scope="module")
def cmu_full():
    from tests.conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA}")
    return cmu_mocap6(SHARED_DATA)


def test_opencap_loads_every_file(shared_data):
    files = sorted((shared_data / "opencap-expert1").glob("*.mot"))
    data = opencap_expert1(shared_data)
    assert [r.trial for r in data.recordings] == [f.stem for f in files] and len(files) == 25
    assert data.subjects == ["expert1"] and data.rate == 100.0 and len(data.joint_names) == 35
    assert all(r.segments == [] for r in data.recordings) and data.labels == []
    labels = {r.trial: r.meta["label"] for r in data.recordings}
    assert labels["squats1"] == "squat" and labels["STS1"] == "sit_to_stand" and labels["DJ1"] == "drop_jump"
    assert {r.meta["label"] for r in data.recordings} == {"squat", "sit_to_stand", "drop_jump", "walking"}
    squats = next(r for r in data.recordings if r.trial == "squats1")
    assert 100.0 < float(squats.select("hip_flexion_r").values.max()) < 110.0
    two = opencap_expert1(shared_data / "opencap-expert1", columns=("arm_flex_r", "hip_flexion_r"))
    assert two.joint_names == ("arm_flex_r", "hip_flexion_r") and len(two) == 25


@pytest.mark.parametrize(
    "stem,expected",
    [("squatsAsym1", ("squat", "asymmetric")), ("STSFast1", ("sit_to_stand", "fast")), ("STS1", ("sit_to_stand", "")),
     ("walkingTO4", ("walking", "toe_out")), ("STSweakLegs1", ("sit_to_stand", "weak_legs")), ("hop2", ("hop", ""))],
)
def test_opencap_label(stem, expected):
    assert opencap_label(stem) == expected


def test_cmu_full_loads_every_routine(shared_data, cmu_full):
    stems = sorted(p.stem for p in (shared_data / "cmu-mocap6" / "amc").glob("*.amc"))
    assert [r.trial for r in cmu_full.recordings] == stems
    assert cmu_full.meta["labels_without_motion"] == ["14_06"] and cmu_full.rate == 100.0
    assert cmu_full.subjects == ["13", "14"] and cmu_full.joint_names == SUBSET_CHANNELS
    for r in cmu_full.recordings:
        frames = sum(1 for line in open(r.source) if line.strip().isdigit())
        assert len(r) == int(np.floor((frames - 1) / 120 * 100 + 1e-6)) + 1
        assert r.segments[0].start == 0 and r.segments[-1].end == len(r)
        assert all(a.end == b.start for a, b in zip(r.segments, r.segments[1:]))  # routines run straight through
        assert all(a.label != b.label for a, b in zip(r.segments, r.segments[1:]))
    assert "squat" in cmu_full.labels and len(cmu_full.demonstrations(label="squat")) >= 2


def test_shipped_subset_equals_raw_files(cmu_full):
    shipped = cmu_mocap6()
    assert [r.trial for r in shipped.recordings] == [r.trial for r in cmu_full.recordings]
    for a, b in zip(shipped.recordings, cmu_full.recordings):
        assert torch.equal(a.values, b.values) and a.segments == b.segments and torch.equal(a.times, b.times)


def test_shipped_subset_is_compact_and_reproducible(shared_data, tmp_path):
    assert SUBSET_PATH.stat().st_size < 2_000_000
    assert (SUBSET_PATH.parent / "LICENSE").is_file() and (SUBSET_PATH.parent / "README.md").is_file()
    fresh = convert(shared_data, tmp_path / "subset.npz")
    with np.load(SUBSET_PATH, allow_pickle=False) as shipped, np.load(fresh, allow_pickle=False) as new:
        assert sorted(shipped.files) == sorted(new.files)
        for key in shipped.files:
            np.testing.assert_array_equal(shipped[key], new[key])
        assert shipped["values_13_29"].dtype == np.float32 and tuple(shipped["channels"]) == SUBSET_CHANNELS


def test_shipped_subset_runs_without_shared():
    data = cmu_mocap6(rate=None)
    assert data.rate == 120.0 and len(data) == 5 and data.recordings[0].values.dtype == torch.float32
    femurs = cmu_mocap6(channels=["rfemur_rx", "lfemur_rx"])
    assert femurs.joint_names == ("rfemur_rx", "lfemur_rx") and femurs.rate == 100.0


def test_cmu_all_channels(shared_data):
    data = cmu_mocap6(shared_data / "cmu-mocap6", channels="all", rate=None)
    assert len(data.joint_names) == 62 and data.joint_names[-1] == "ltoes_rx" and data.rate == 120.0


def test_cmu_10fps_mat(shared_data):
    data = cmu_mocap6_10fps(shared_data)
    assert [r.trial for r in data.recordings] == ["13_29", "13_30", "13_31", "14_06", "14_14", "14_20"]
    assert data.rate == 10.0 and len(data.joint_names) == 12 and "rtibia_rx" in data.joint_names
    assert all(r.segments[-1].end == len(r) for r in data.recordings)


def test_missing_folder_is_clear(tmp_path):
    with pytest.raises(DataFileNotFoundError, match=r"opencap-expert1.*TORCHMOTION_DATA"):
        opencap_expert1(tmp_path)
    with pytest.raises(DataFileNotFoundError, match="cmu-mocap6"):
        cmu_mocap6(tmp_path)


def test_every_label_file_agrees_with_mocap6_mat(shared_data):
    from torchmotion.data import CMU_ACTIONS, read_cmu_labels

    mat = {r.trial: r for r in cmu_mocap6_10fps(shared_data).recordings}
    files = sorted((shared_data / "cmu-mocap6" / "truelabels").glob("*.txt"))
    assert [f.stem for f in files] == sorted(mat)  # 14_06 too: its labels are here, its AMC file is not
    for path in files:
        labels = read_cmu_labels(path)
        frames = mat[path.stem]
        # MakeDataset.m drops block 0 (for the autoregressive Xprev): frame t of the .mat is label t + 1
        rebuilt = [s.label for s in frames.segments for _ in range(s.end - s.start)]
        assert rebuilt == [CMU_ACTIONS[k - 1] for k in labels[1:].tolist()]
        assert labels.shape[0] == len(frames) + 1 and float(frames.times[0]) == 0.1


def test_shipped_angles_match_mocap6_mat_block_means(shared_data):
    """Independent check of the AMC reading and the subset: mocap6.mat's own preprocessing of the same channels
    (mean removed, 12-frame block means, block 0 dropped) reproduced from the shipped 120 Hz values."""
    mat = {r.trial: r for r in cmu_mocap6_10fps(shared_data).recordings}
    for rec in cmu_mocap6(rate=None).recordings:
        reference = mat[rec.trial]
        for channel in ("lowerback_rx", "rtibia_rx", "ltibia_rx"):
            x = rec.select(channel).values[:, 0].double().numpy()
            x = x - x.mean()
            n_full = len(x) // 12
            blocks = x[: n_full * 12].reshape(n_full, 12).mean(1)
            expected = reference.select(channel).values[: n_full - 1, 0].double().numpy()
            np.testing.assert_allclose(blocks[1:], expected, atol=1e-3)
