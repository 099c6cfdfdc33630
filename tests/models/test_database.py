"""MotionDatabase: stacked evaluation equals per-model evaluation, portable file round trip, bad files."""

from __future__ import annotations

import pickle

import pytest
import torch

from tests.models._data import JOINTS2, synthetic_demos
from torchmotion.models import PPCA, DatabaseFormatError, MotionDatabase, ProMP
from torchmotion.models.database import write_database_file


def _data(n=10, N=25):
    a, da = synthetic_demos(n=n, N=N, seed=0)
    b, db = synthetic_demos(n=n, N=N, seed=1)
    c, dc = synthetic_demos(n=n, N=N, seed=2)
    return {"squat": (a, da), "stoop": (b + 10, db * 0.9), "lift": (c * 0.5, dc * 1.2)}


@pytest.fixture(params=["ppca", "promp", "mixed"])
def database(request):
    data = _data()
    if request.param == "mixed":
        return MotionDatabase({
            "squat": PPCA(3).fit(*data["squat"], JOINTS2, 100.0),
            "stoop": ProMP(6).fit(*data["stoop"], JOINTS2, 100.0),
            "lift": PPCA(2, interpolation="linear").fit(*data["lift"], JOINTS2, 100.0),
        }, log_prior=torch.tensor([0.5, 0.3, 0.2], dtype=torch.float64).log())
    options = {"n_latent": 3} if request.param == "ppca" else {"n_basis": 6}
    return MotionDatabase.from_aligned(data, model=request.param, joint_names=JOINTS2, rate=100.0, **options)


def test_stacked_equals_each_model(database):
    st = database.stacked()
    g = torch.Generator().manual_seed(0)
    s = torch.rand(4, 3, 7, generator=g, dtype=torch.float64)  # (B, M, T)
    y = torch.randn(4, 7, 2, generator=g, dtype=torch.float64) * 5 + 20
    H, b = st.basis(s)
    dH, db = st.basis_derivative(s)
    lp = st.log_prob(y, s)
    mean, var = st.predict_mean_var(s)
    mu_c, Sigma_c, nis = st.condition(s, y, process_noise=1e-3)
    assert H.shape == (4, 3, 7, 2, st.n_latent) and lp.shape == (4, 3) and nis.shape == (4, 3)
    for j, model in enumerate(database.models):
        k = model.n_latent
        Hj, bj = model.basis(s[:, j])
        torch.testing.assert_close(H[:, j, ..., :k], Hj)
        assert torch.equal(H[:, j, ..., k:], torch.zeros_like(H[:, j, ..., k:]))
        torch.testing.assert_close(b[:, j], bj)
        torch.testing.assert_close(dH[:, j, ..., :k], model.basis_derivative(s[:, j])[0])
        torch.testing.assert_close(st.mean_derivative(s)[:, j], model.mean_derivative(s[:, j]))
        torch.testing.assert_close(lp[:, j], model.log_prob(y, s[:, j]))
        m_j, v_j = model.predict_mean_var(s[:, j])
        torch.testing.assert_close(mean[:, j], m_j)
        torch.testing.assert_close(var[:, j], v_j)
        cond, nis_j = model.condition(s[:, j], y, process_noise=1e-3)
        torch.testing.assert_close(mu_c[:, j, :k], cond.prior_mean)
        torch.testing.assert_close(Sigma_c[:, j, :k, :k], cond.prior_covariance)
        torch.testing.assert_close(nis[:, j], nis_j)
    torch.testing.assert_close(st.sigma_avg, torch.stack([m.sigma_avg() for m in database.models]))
    torch.testing.assert_close(st.duration, torch.stack([m.duration for m in database.models]))
    torch.testing.assert_close(database.log_prior.exp().sum(), torch.tensor(1.0, dtype=torch.float64))


def test_save_load_round_trip_is_exact(database, tmp_path):
    for model in database.models:
        model.noise_scale = torch.tensor(2.5, dtype=torch.float64)
    path = database.save(tmp_path / "db.pt")
    assert not list(tmp_path.glob(".*tmp"))
    raw = torch.load(path, weights_only=True)
    assert raw["format_version"] == 2 and raw["checksum"]["algorithm"] == "sha256" and raw["joint_names"] == list(JOINTS2) and raw["rate"] == 100.0
    loaded = MotionDatabase.load(path)
    assert loaded.names == database.names and loaded.joint_names == JOINTS2 and loaded.rate == 100.0
    assert torch.equal(loaded.log_prior, database.log_prior)
    for a, b in zip(database.models, loaded.models):
        assert type(a) is type(b) and a.config() == b.config()
        for key, value in a.state_tensors().items():
            assert torch.equal(value, b.state_tensors()[key]), key
    s = torch.rand(2, 3, 5, dtype=torch.float64)
    y = torch.randn(2, 5, 2, dtype=torch.float64)
    assert torch.equal(loaded.stacked().log_prob(y, s), database.stacked().log_prob(y, s))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_load_rejects_bad_files(tmp_path):
    db = MotionDatabase.from_aligned(_data(), model="ppca", joint_names=JOINTS2, rate=100.0, n_latent=2)
    path = db.save(tmp_path / "db.pt")
    data = path.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatabaseFormatError, match="cut.pt.*truncated"):
        MotionDatabase.load(tmp_path / "cut.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(DatabaseFormatError, match="text.pt"):
        MotionDatabase.load(tmp_path / "text.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(DatabaseFormatError, match="foreign.pt: not a torchmotion database"):
        MotionDatabase.load(tmp_path / "foreign.pt")
    newer = db.to_dict()
    newer["format_version"] = 99
    torch.save(newer, tmp_path / "newer.pt")
    with pytest.raises(DatabaseFormatError, match="version 99.*up to version 2"):
        MotionDatabase.load(tmp_path / "newer.pt")
    broken = db.to_dict()
    del broken["models"][0]["state"]["table"]
    write_database_file(broken, tmp_path / "broken.pt")  # a consistent checksum: the structure is what is wrong
    with pytest.raises(DatabaseFormatError, match="missing \\['table'\\]"):
        MotionDatabase.load(tmp_path / "broken.pt")
    with open(tmp_path / "pickle.pt", "wb") as f:  # arbitrary pickles are refused by weights_only
        pickle.dump(object(), f)
    with pytest.raises(DatabaseFormatError):
        MotionDatabase.load(tmp_path / "pickle.pt")
    with pytest.raises(FileNotFoundError, match="nothere.pt"):
        MotionDatabase.load(tmp_path / "nothere.pt")


def test_database_input_errors():
    data = _data()
    with pytest.raises(ValueError, match="unknown model"):
        MotionDatabase.from_aligned(data, model="gp", joint_names=JOINTS2)
    with pytest.raises(ValueError, match="motion 'squat'.*too few"):
        MotionDatabase.from_aligned({"squat": (data["squat"][0][:4], data["squat"][1][:4])}, model="ppca",
                                    joint_names=JOINTS2, n_latent=3)
    db = MotionDatabase.from_aligned(data, model="promp", joint_names=JOINTS2, n_basis=5)
    st = db.stacked()
    with pytest.raises(ValueError, match="hip_flexion_r"):
        st.log_prob(torch.zeros(1, 4, 3, dtype=torch.float64), torch.rand(1, 3, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="M=3"):
        st.mean(torch.rand(1, 2, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        st.mean(torch.full((3, 4), 1.5, dtype=torch.float64))
    other = PPCA(2).fit(data["squat"][0][..., :1], data["squat"][1], ("hip_flexion_r",), 100.0)
    with pytest.raises(ValueError, match="joints"):
        MotionDatabase({"a": db.models[0], "b": other})
    with pytest.raises(KeyError, match="holds"):
        db["jump"]
    assert db["stoop"] is db.models[1]


def test_em_options_and_masks_pass_through():
    data = _data()
    a, da = data["squat"]
    mask = torch.ones(a.shape, dtype=torch.bool)
    mask[0, 3, 1] = False
    db = MotionDatabase.from_aligned({"squat": (a, da, mask), "stoop": data["stoop"]}, model="ppca",
                                     joint_names=JOINTS2, n_latent=2, method="em")
    assert db.models[0]._fit_options == {"method": "em"} and len(db.models[0].log_likelihood_history_) > 1
