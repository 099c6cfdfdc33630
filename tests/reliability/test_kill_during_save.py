"""kill -9 during MotionDatabase.save: the previous file always loads intact, no temporary files pile up (issue 18).

A child process saves a database over and over (each save with another noise scale); the test kills it with
SIGKILL at a random moment, 10 times (CI-sized; the issue's hand run did 50). After each kill the target must load
(checksum verified) as one of the saved versions, and at most the one temporary file of the kill just made may be
present: the next writer deletes it (torchmotion/_atomic.py). A final save leaves none.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pytest
import torch

from tests.conftest import REPO_ROOT
from torchmotion.models import MotionDatabase, ProMP

pytestmark = [pytest.mark.slow, pytest.mark.skipif(os.name != "posix", reason="SIGKILL is POSIX")]

KILLS = 10

CHILD = """
import sys
import torch
from torchmotion.models import MotionDatabase
db = MotionDatabase.load(sys.argv[1])
target = sys.argv[2]
print("ready", flush=True)
i = 0
while True:
    i += 1
    db.models[0].noise_scale = torch.tensor(float(i), dtype=torch.float64)
    db.save(target)
"""


def _database() -> MotionDatabase:
    g = torch.Generator().manual_seed(0)
    s = torch.linspace(0, 1, 60, dtype=torch.float64)
    demos = torch.stack([torch.sin(3 * s)[:, None] * torch.randn(8, generator=g, dtype=torch.float64) * 10
                         + torch.randn(60, 8, generator=g, dtype=torch.float64) for _ in range(6)])
    names = tuple(f"joint{k}" for k in range(8))
    # 8 joints x 60 bases: a 480 x 480 covariance, about 2 MB a save, so that most of the child's time is a save
    return MotionDatabase({"reach": ProMP(60).fit(demos, torch.full((6,), 2.0), names, 100.0)})


def _temporaries(folder, name):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f".{name}.") and p.name.endswith(".tmp"))


def test_kill_during_save_keeps_the_previous_file_and_cleans_up(tmp_path):
    seed = _database().save(tmp_path / "seed.pt")
    target = MotionDatabase.load(seed).save(tmp_path / "db.pt")
    reference = MotionDatabase.load(seed).models[0].state_tensors()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO_ROOT)}
    rng = random.Random(0)
    left_behind = []
    for kill in range(KILLS):
        child = subprocess.Popen([sys.executable, "-c", CHILD, str(seed), str(target)], cwd=REPO_ROOT, env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == "ready", child.stderr.read()
            time.sleep(rng.uniform(0.2, 0.6))
            assert child.poll() is None, child.stderr.read()
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=30)
            child.stdout.close()
            child.stderr.close()
        loaded = MotionDatabase.load(target)  # a complete file, its checksum verified
        state = loaded.models[0].state_tensors()
        assert float(state["noise_scale"]) >= 1.0
        for key, value in reference.items():
            if key != "noise_scale":
                assert torch.equal(state[key], value), (kill, key)
        temporaries = _temporaries(tmp_path, "db.pt")
        # only the file of the writer just killed may be left: earlier ones were deleted by the next writer
        assert len(temporaries) <= 1, f"after kill {kill + 1}: {temporaries}"
        left_behind.append(len(temporaries))
    assert sum(left_behind) >= 1, "no kill landed inside a save: the test did not exercise the cleanup"
    MotionDatabase.load(target).save(target)
    assert _temporaries(tmp_path, "db.pt") == []
    print(f"{KILLS} kills, {sum(left_behind)} landed mid-save (a temporary file left, deleted by the next save)")
