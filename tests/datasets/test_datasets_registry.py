"""Dataset registry: names, load(), info(), default root from TORCHMOTION_DATA, unknown names."""

from __future__ import annotations

import pytest

from torchmotion.data import UnknownDatasetError
from torchmotion.datasets import cmu_mocap6, default_root, info, load, paper_like, registry


def test_registry_names():
    names = set(registry())
    assert {"paper_like", "opencap_expert1", "cmu_mocap6", "cmu_mocap6_full", "cmu_mocap6_10fps"} <= names


def test_unknown_name_lists_known():
    with pytest.raises(UnknownDatasetError, match=r"unknown dataset 'squats'; known datasets: paper_like, cmu_mocap6"):
        load("squats")
    with pytest.raises(ValueError):
        info("nope")


def test_load_normalises_names():
    assert load("Paper-Like").counts() == paper_like().counts()
    assert load("paper_like", seed=3, joints=("hip_flexion_r",)).joint_names == ("hip_flexion_r",)
    assert load("cmu_mocap6", channels=["rtibia_rx"], rate=50.0).rate == 50.0


def test_cheap_counts_agree_with_loading():
    summary = {row["name"]: row for row in info()}
    data = paper_like()
    assert (summary["paper_like"]["recordings"], summary["paper_like"]["demonstrations"]) == (len(data), 275)
    shipped = cmu_mocap6()
    assert summary["cmu_mocap6"]["recordings"] == len(shipped)
    assert summary["cmu_mocap6"]["demonstrations"] == sum(len(r.segments) for r in shipped.recordings)
    assert summary["paper_like"]["present"] and summary["cmu_mocap6"]["present"]


def test_root_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHMOTION_DATA", str(tmp_path))
    assert default_root() == tmp_path
    row = info("opencap_expert1")[0]
    assert row["present"] is False and row["expected"] == str(tmp_path / "opencap-expert1")
    assert row["recordings"] is None
    monkeypatch.delenv("TORCHMOTION_DATA")
    monkeypatch.chdir(tmp_path)
    assert default_root() == tmp_path.parent / "shared" / "data"


def test_present_with_shared(shared_data):
    rows = {row["name"]: row for row in info(root=shared_data)}
    assert rows["opencap_expert1"]["present"] and rows["opencap_expert1"]["recordings"] == 25
    assert rows["cmu_mocap6_10fps"]["recordings"] == 6
    assert (rows["cmu_mocap6_full"]["recordings"], rows["cmu_mocap6_full"]["demonstrations"]) == (5, 30)
    assert len(load("opencap-expert1", root=shared_data)) == 25
