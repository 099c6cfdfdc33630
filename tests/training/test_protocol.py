"""Fold protocol helpers: epoch selection sees only the tuning subject; pooling weights folds by pair counts."""

from __future__ import annotations

import pytest

from torchmotion.training.pairs import fold_split
from torchmotion.online import OnlineConfig
from torchmotion.training.protocol import pool, select_epoch


def test_fold_split_roles_are_disjoint_and_every_subject_is_held_out_once():
    subjects = [f"S{k}" for k in range(1, 9)]
    held = []
    for fold in range(8):
        split = fold_split(subjects, fold, n_tune=2)
        roles = set(split.train) | set(split.tune) | {split.test}
        assert roles == set(subjects) and len(split.train) + len(split.tune) + 1 == 8
        assert split.test not in split.tune and not set(split.tune) & set(split.train)
        held.append(split.test)
    assert sorted(held) == subjects
    with pytest.raises(ValueError, match="at least 3 subjects"):
        fold_split(["a", "b"], 0)


def test_select_epoch_keeps_intent_accuracy_and_falls_back_to_hand_set():
    hand = {"intent_accuracy": 0.75, "nlpd": 10.0}
    epochs = [{"epoch": 0, "val": {"intent_accuracy": 0.70, "nlpd": 2.0}, "noise": {"q": 1.0}},
              {"epoch": 1, "val": {"intent_accuracy": 0.7499999, "nlpd": 4.0}, "noise": {"q": 2.0}},  # float32 tie
              {"epoch": 2, "val": {"intent_accuracy": 0.80, "nlpd": 5.0}, "noise": {"q": 3.0}}]
    assert select_epoch(epochs, hand)["epoch"] == 1
    worse = [{"epoch": 0, "val": {"intent_accuracy": 0.5, "nlpd": 1.0}, "noise": {}}]
    chosen = select_epoch(worse, hand)
    assert chosen["epoch"] == -1 and chosen["noise"]["conditioning_noise"] == OnlineConfig().conditioning_noise
    assert chosen["noise"]["process_noise"] == OnlineConfig().process_noise  # OnlineConfig fields, per sample
    assert select_epoch(worse, hand, hand={"gamma": 3.0})["noise"] == {"gamma": 3.0}


def test_pool_weights_by_counts():
    def scores(acc, n):
        out = {}
        for s in ["", "_20", "_50", "_80"]:
            out.update({f"intent_accuracy{s}": acc, f"rmse{s}": 1.0, f"lpd{s}": -acc, f"nlpd{s}": acc,
                        f"count{s}": n})
        return out

    pooled = pool([{"hand": scores(1.0, 10.0)}, {"hand": scores(0.0, 30.0)}], "hand")
    assert pooled["intent_accuracy"] == pytest.approx(0.25) and pooled["count_50"] == 40.0


def test_select_epoch_can_also_keep_the_prediction_error():
    hand = {"intent_accuracy": 0.75, "nlpd": 10.0, "rmse": 5.0}
    epochs = [{"epoch": 0, "val": {"intent_accuracy": 0.8, "nlpd": 3.0, "rmse": 6.0}, "noise": {}},
              {"epoch": 1, "val": {"intent_accuracy": 0.8, "nlpd": 6.0, "rmse": 4.0}, "noise": {}}]
    assert select_epoch(epochs, hand)["epoch"] == 0
    assert select_epoch(epochs, hand, keep_rmse=True)["epoch"] == 1
