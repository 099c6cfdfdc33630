"""The README stays true: its test command is what CI runs, and its Python tour runs as written."""

from __future__ import annotations

import re
import subprocess
import sys

from tests.conftest import REPO_ROOT

README = (REPO_ROOT / "README.md").read_text()


def _bash_blocks() -> list[str]:
    return re.findall(r"```bash\n(.*?)```", README, flags=re.S)


def test_readme_opens_with_two_commands_and_the_second_is_what_ci_runs():
    blocks = _bash_blocks()
    assert len(blocks) >= 2, "README must open with two commands (main job, tests)"
    main_job, tests = blocks[0].strip(), blocks[1].strip()
    assert "torchmotion evaluate" in main_job
    ci = (REPO_ROOT / ".ci" / "run").read_text()
    pytest_command = tests.split("&&")[-1].strip()
    assert pytest_command in ci, f"CI does not run the README's test command {pytest_command!r}"
    assert "pip install -q torch==2.13.0" in tests and "torch==2.13.0" in ci


def test_readme_main_job_leaves_the_clone_clean():
    """The main job writes into an ignored folder, never over the committed reports."""
    import shlex

    from torchmotion.cli import parse_args

    main_job = _bash_blocks()[0].strip().split("&&")[-1].strip()
    argv = shlex.split(main_job)
    assert argv[0].endswith("torchmotion")
    args = parse_args(argv[1:])
    assert args.out is None or not args.out.startswith("reports"), "the README must not overwrite reports/"
    ignored = [line.strip() for line in (REPO_ROOT / ".gitignore").read_text().splitlines()]
    assert "/runs/" in ignored, "the evaluate command's default output folder runs/ must be ignored by git"
    from torchmotion._cli import evaluate

    assert evaluate.default_out("paper").parts[0] == "runs"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_readme_python_tour_runs(tmp_path):
    block = _python_blocks()[0]
    (tmp_path / "checkpoints").mkdir()
    script = tmp_path / "tour.py"
    script.write_text("import torch\ntorch.set_num_threads(1)\n" + block + "\nprint('tour ok', out.active.shape)\n")
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "tour ok" in done.stdout
    assert (tmp_path / "checkpoints" / "paper_ppca.pt").is_file()


def test_readme_movement_primitives_example_runs(tmp_path):
    """The "Coming from movement_primitives" example learns from time-stamped demonstrations and prints."""
    (block,) = [b for b in _python_blocks() if "ProMP(n_basis" in b]
    script = tmp_path / "promp_example.py"
    script.write_text("import torch\ntorch.set_num_threads(1)\n" + block)
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    printed = re.search(r"mean at s=0.5 \[([-0-9.e]+), [-0-9.e]+\], conditioned \[([-0-9.e]+), [-0-9.e]+\], "
                        r"samples \(5, 51, 2\)", done.stdout)
    assert printed, done.stdout
    # conditioning on 70 deg at mid-motion moves the shoulder's mean there from the demonstrations' mean
    assert abs(float(printed.group(2)) - 70.0) < abs(float(printed.group(1)) - 70.0)
