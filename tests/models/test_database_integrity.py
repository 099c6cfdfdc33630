"""Database files: a checksum over the stored tensors, value checks at load, files that are not databases.

Every refusal is a DatabaseFormatError naming the file (issue 18).
"""

from __future__ import annotations

import pickle
import random

import pytest
import torch

from tests.models._data import JOINTS2, synthetic_demos
from torchmotion.models import PPCA, DatabaseFormatError, MotionDatabase, ProMP
from torchmotion.models.database import NOT_A_DATABASE, content_digest, write_database_file


def _database(kind="mixed"):
    a, da = synthetic_demos(n=8, N=20, seed=0)
    b, db = synthetic_demos(n=8, N=20, seed=1)
    if kind == "ppca":
        return MotionDatabase({"squat": PPCA(2).fit(a, da, JOINTS2, 100.0), "stoop": PPCA(2).fit(b + 5, db, JOINTS2, 100.0)})
    return MotionDatabase({"squat": PPCA(2).fit(a, da, JOINTS2, 100.0), "stoop": ProMP(5).fit(b + 5, db, JOINTS2, 100.0)})


def _same(a: MotionDatabase, b: MotionDatabase) -> bool:
    if a.names != b.names or a.joint_names != b.joint_names or a.rate != b.rate:
        return False
    if not torch.equal(a.log_prior, b.log_prior):
        return False
    for x, y in zip(a.models, b.models):
        if type(x) is not type(y) or x.config() != y.config() or x.rate != y.rate:
            return False
        sx, sy = x.state_tensors(), y.state_tensors()
        if sx.keys() != sy.keys() or not all(torch.equal(sx[k], sy[k]) for k in sx):
            return False
    return True


def test_flipped_bytes_are_refused_naming_the_file(tmp_path):
    """40 seeds of 3 random byte flips: each file is refused, or (flips in zip padding) loads unchanged."""
    db = _database()
    path = db.save(tmp_path / "db.pt")
    data = path.read_bytes()
    refused = 0
    for seed in range(40):
        rng = random.Random(seed)
        damaged = bytearray(data)
        for _ in range(3):
            k = rng.randrange(len(damaged))
            damaged[k] ^= 1 << rng.randrange(8)
        target = tmp_path / f"flipped{seed}.pt"
        target.write_bytes(bytes(damaged))
        try:
            loaded = MotionDatabase.load(target)
        except DatabaseFormatError as error:
            assert f"flipped{seed}.pt" in str(error)
            refused += 1
            continue
        assert _same(loaded, db), f"seed {seed}: flipped bytes loaded as changed parameters"
    assert refused >= 30  # nearly every flip lands in the pickle or a tensor (the zip's padding is small)


def test_a_changed_tensor_value_fails_the_checksum(tmp_path):
    db = _database()
    raw = db.to_dict()
    path = write_database_file(raw, tmp_path / "db.pt")
    stored = torch.load(path, weights_only=True)
    assert stored["checksum"]["digest"] == content_digest(raw)
    stored["models"][0]["state"]["table"][3, 1] += 12840.0  # the shifted table entry
    torch.save(stored, tmp_path / "edited.pt")
    with pytest.raises(DatabaseFormatError, match="edited.pt: checksum mismatch"):
        MotionDatabase.load(tmp_path / "edited.pt")
    stored = torch.load(path, weights_only=True)
    stored["models"][1]["config"]["width"] *= 1.5  # not a tensor: covered too
    torch.save(stored, tmp_path / "width.pt")
    with pytest.raises(DatabaseFormatError, match="width.pt: checksum mismatch"):
        MotionDatabase.load(tmp_path / "width.pt")


def test_version_1_files_without_checksum_are_refused(tmp_path):
    raw = _database().to_dict()
    raw["format_version"] = 1
    torch.save(raw, tmp_path / "old.pt")
    with pytest.raises(DatabaseFormatError, match="old.pt: database format version 1 carries no checksum.*fit"):
        MotionDatabase.load(tmp_path / "old.pt")
    unsealed = _database().to_dict()
    torch.save(unsealed, tmp_path / "unsealed.pt")
    with pytest.raises(DatabaseFormatError, match="unsealed.pt: no valid checksum"):
        MotionDatabase.load(tmp_path / "unsealed.pt")


@pytest.mark.parametrize("model, field, index, value, expected", [
    (0, "prior_mean", (1,), float("nan"), r"'squat' \(PPCA\): field 'prior_mean' holds 1 non-finite value\(s\) of 2 \(1 NaN, 0 inf\)"),
    (0, "table", (2, 3), float("inf"), r"'squat' \(PPCA\): field 'table' holds 1 non-finite value\(s\) of 120 \(0 NaN, 1 inf\)"),
    (1, "noise_covariance", (0,), float("nan"), r"'stoop' \(ProMP\): field 'noise_covariance' holds 1 non-finite"),
    (1, "prior_mean", (slice(None),), float("nan"), r"'prior_mean' holds 10 non-finite value\(s\) of 10 \(10 NaN"),
    (1, "noise_covariance", (1,), -1.0, r"'noise_covariance' holds 1 variance\(s\) <= 0"),
    (0, "duration", (), 0.0, r"'duration' is 0.0; expected a positive number"),
    (0, "noise_scale", (), -2.0, r"'noise_scale' is -2.0"),
])
def test_bad_stored_values_are_refused_with_model_field_and_count(tmp_path, model, field, index, value, expected):
    raw = _database().to_dict()
    raw["models"][model]["state"][field][index] = value
    path = write_database_file(raw, tmp_path / "bad.pt")  # a valid checksum: the values themselves are wrong
    with pytest.raises(DatabaseFormatError, match="bad.pt: model .*" + expected):
        MotionDatabase.load(path)


def test_covariances_must_be_symmetric_psd_and_shapes_must_fit(tmp_path):
    raw = _database().to_dict()
    cov = raw["models"][1]["state"]["prior_covariance"]
    eigval, eigvec = torch.linalg.eigh(cov)
    eigval[0] = -0.1 * eigval[-1]  # one clearly negative direction
    raw["models"][1]["state"]["prior_covariance"] = (eigvec * eigval) @ eigvec.mT
    with pytest.raises(DatabaseFormatError, match="'stoop' \\(ProMP\\): field 'prior_covariance' is not positive "
                                                  "semi-definite"):
        MotionDatabase.load(write_database_file(raw, tmp_path / "npsd.pt"))
    raw = _database().to_dict()
    raw["models"][0]["state"]["prior_covariance"][0, 1] = 0.5
    with pytest.raises(DatabaseFormatError, match="'prior_covariance' is not symmetric"):
        MotionDatabase.load(write_database_file(raw, tmp_path / "asym.pt"))
    raw = _database().to_dict()
    raw["models"][0]["state"]["table"] = raw["models"][0]["state"]["table"][:, :-1].clone()
    with pytest.raises(DatabaseFormatError, match="field 'table' has shape \\(20, 5\\), expected \\(20, 6\\)"):
        MotionDatabase.load(write_database_file(raw, tmp_path / "shape.pt"))
    # round-off of a PSD matrix passes: a rank-deficient PSD covariance (PPCA-like) loads
    raw = _database().to_dict()
    v = torch.randn(10, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    raw["models"][1]["state"]["prior_covariance"] = v @ v.mT
    assert MotionDatabase.load(write_database_file(raw, tmp_path / "rank3.pt")).names == ["squat", "stoop"]


def test_float32_databases_pass_the_checks(tmp_path):
    db = _database().float()
    loaded = MotionDatabase.load(db.save(tmp_path / "f32.pt"))
    assert loaded.models[1].prior_covariance.dtype == torch.float32 and _same(loaded, db)


def test_models_disagreeing_on_rate_name_the_file(tmp_path):
    raw = _database().to_dict()
    raw["models"][1]["rate"] = 50.0
    with pytest.raises(DatabaseFormatError, match="rates.pt: .*'stoop' was learned at 50.0 Hz"):
        MotionDatabase.load(write_database_file(raw, tmp_path / "rates.pt"))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_files_that_are_not_databases_say_so(tmp_path):
    (tmp_path / "text.pt").write_text("hello")
    (tmp_path / "random.pt").write_bytes(bytes(random.Random(0).randrange(256) for _ in range(4000)))
    with open(tmp_path / "pickle.pt", "wb") as f:
        pickle.dump({"a": 1}, f)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    torch.save(torch.nn.Linear(2, 2), tmp_path / "module.pt")  # a pickled module: refused by weights_only
    torch.save({"state_dict": {}, "torchmotion": {}}, tmp_path / "tuning.ckpt")
    for name in ("text.pt", "random.pt", "pickle.pt", "foreign.pt", "module.pt", "tuning.ckpt"):
        with pytest.raises(DatabaseFormatError) as info:
            MotionDatabase.load(tmp_path / name)
        assert str(info.value).startswith(f"{tmp_path / name}: {NOT_A_DATABASE}"), str(info.value)
    with pytest.raises(DatabaseFormatError, match="torchmotion export"):
        MotionDatabase.load(tmp_path / "tuning.ckpt")
    data = _database().save(tmp_path / "db.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatabaseFormatError, match="cut.pt: damaged or truncated"):
        MotionDatabase.load(tmp_path / "cut.pt")
    with pytest.raises(DatabaseFormatError, match="is a folder"):
        MotionDatabase.load(tmp_path)
