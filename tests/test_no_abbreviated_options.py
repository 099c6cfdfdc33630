"""Every command-line parser users run refuses abbreviated options: ``--o`` must not silently mean ``--out``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for folder in ("torchmotion", "train", "benchmarks") for p in (REPO_ROOT / folder).rglob("*.py"))


def _parser_calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", None)
            if name in ("ArgumentParser", "add_parser"):
                yield node


def test_every_argparse_parser_refuses_abbreviations():
    calls = 0
    bad = []
    for path in SCRIPTS:
        for call in _parser_calls(ast.parse(path.read_text(), str(path))):
            calls += 1
            flags = {k.arg: k.value for k in call.keywords}
            value = flags.get("allow_abbrev")
            if not (isinstance(value, ast.Constant) and value.value is False):
                bad.append(f"{path.relative_to(REPO_ROOT)}:{call.lineno}")
    assert calls >= 8, calls  # the scan found the parsers (cli, its subcommands, protocol, benchmarks)
    assert not bad, f"parsers that accept abbreviated options: {bad}"


def test_a_benchmark_script_rejects_a_prefix(capsys):
    import runpy
    import sys

    argv = sys.argv
    sys.argv = ["bench_dtw.py", "--h"]  # a prefix of --help (and of any --h... option): must be refused
    try:
        with pytest.raises(SystemExit) as exit_:
            runpy.run_path(str(REPO_ROOT / "benchmarks" / "bench_dtw.py"), run_name="__main__")
    finally:
        sys.argv = argv
    assert exit_.value.code == 2 and "--h" in capsys.readouterr().err
