"""Summary and report from hand-made records: pooled tables, losses to baselines, atomic files."""

import json

import pytest
import torch

from torchmotion.evaluation import metrics as M
from torchmotion.evaluation.config import load_config
from torchmotion.evaluation.experiments import RunState
from torchmotion.evaluation.report import write_report
from torchmotion.evaluation.summary import summarise


def _score(mae, n=10):
    return M.PredictionScore(n, mae * n, 1.0 * n, n // 2)


def _state():
    cfg = load_config(None, models={"ppca": {"n_latent": 5}})
    cfg["evaluation"]["levels"] = [0.2, 0.5]
    info = {"dataset": "hand", "labels": ["squat", "stoop"], "lift_labels": [], "joints": ["a", "b"], "rate": 100.0,
            "folds": ["S1"], "streams": 1, "test_demonstrations": 2}
    st = RunState(cfg, info)
    st.onset["ppca"] = [M.onset_counts([105, 300], [(100, 200), (400, 500)], 10)]
    st.phase_runs["ppca"] = [{"final_phase": 0.95, "failed": False, "speed": torch.ones(3), "phase": torch.linspace(0, 1, 3)},
                             {"final_phase": 0.5, "failed": True, "speed": torch.ones(3), "phase": torch.linspace(0, .5, 3)}]
    recs = []
    for seg, label in ((0, "squat"), (1, "stoop")):
        for level in (0.2, 0.5):
            r = {"fold": "S1", "trial": "t", "segment": seg, "label": label, "level": level, "oracle": _score(3.0)}
            if seg == 1:
                r["status"] = M.ONSET_FAILURE
            else:
                r.update(status=M.REGISTERED, correct=level == 0.5, nn_dtw=True, framework=_score(10.0),
                         model_mean=_score(12.0), hold_last=_score(4.0 if level == 0.2 else 20.0))
            recs.append(r)
    st.instances["ppca"] = recs
    st.time("ppca", "iekf_update", 0.02, 10)
    return st


def test_summary_pools_tables_and_names_losses():
    s = summarise(_state())
    k = s["models"]["ppca"]
    assert k["onset"]["true_positives"] == 1 and k["onset"]["false_positives"] == 1 and k["onset"]["missed"] == 1
    assert k["phase"] == {"runs": 2, "failures": 1, "success_rate": 50.0}
    assert k["intent"]["all"]["instances"] == 4 and k["intent"]["all"]["registered"] == 2
    assert k["intent"]["all"]["accuracy"] == 50.0 and k["intent"]["all"]["overall"] == 25.0
    assert k["prediction"]["0.2"]["framework"]["mae_deg"] == pytest.approx(10.0)
    assert k["prediction"]["0.2"]["oracle"]["n"] == 20  # oracle is scored on every demonstration
    assert k["timing_ms"]["iekf_update"] == pytest.approx(2.0)
    losses = s["losses_to_baselines"]
    # hold-last beats the framework at 20 % (4 < 10); NN-DTW beats intent at 20 % (100 % vs 0 %)
    assert {(d["baseline"], d["level"]) for d in losses} == {("hold_last", "0.2"), ("nn_dtw", "0.2")}


def test_write_report_files(tmp_path):
    summary = write_report(_state(), tmp_path, figures=True)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["models"]["ppca"]["intent"]["all"]["correct"] == 1
    assert data["versions"]["torch"] == torch.__version__
    md = (tmp_path / "report.md").read_text()
    assert "IV-C Intent estimation" in md and "| Overall performance (%) | 25.0 | 77 |" in md
    assert "framework 10.00 vs hold_last 4.00" in md
    assert "fig3_phase_ppca.png" in summary["figures"] and (tmp_path / "fig3_phase_ppca.png").stat().st_size > 1000
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_report_quotes_the_study_only_for_its_own_motions_and_counts_folds_in_words(tmp_path):
    state = _state()
    write_report(state, tmp_path / "a", figures=False)
    md = (tmp_path / "a" / "report.md").read_text()
    assert "1 fold (subject held out: S1), 1 held-out stream with 2 labelled demonstrations" in md
    assert "| IEKF success (%) | 50.00 | 92.55 |" in md and "quoted for orientation only" in md
    other = _state()
    other.info = {**other.info, "labels": ["jumping_jack", "knee_raise"], "folds": ["13"], "possible_folds": 2}
    for r in other.instances["ppca"]:
        r["label"] = {"squat": "jumping_jack", "stoop": "knee_raise"}[r["label"]]
    write_report(other, tmp_path / "b", figures=False)
    md = (tmp_path / "b" / "report.md").read_text()
    assert "1 of the 2 folds of the full protocol (subject held out: 13)" in md
    # none of the study's figures for squats and stoops beside another pair of motions: 92.55 %, 87 %, 77 %
    assert "92.55" not in md and "| 77 |" not in md and "study (PPCA)" not in md and "study PPCA" not in md
    assert "| IEKF success (%) | 50.00 |" in md and "baselines scored on the same instances" in md
    assert json.loads((tmp_path / "b" / "results.json").read_text())["study"] is None
