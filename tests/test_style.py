"""The tree's own checks, run by the README's test command (so CI runs them): one formatter
(``ruff format``), ruff's lint rules, mypy over the package, and the import-layer contracts
(import-linter, configured in ``pyproject.toml``) where they are configured."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TREES = ["src", "tests"]


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)


def _tool(name: str) -> str:
    exe = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if exe is None:
        pytest.fail(f"{name} is not installed (pip install -e '.[test]' -c constraints.txt)")
    return exe


def test_ruff_format_is_clean() -> None:
    r = _run(_tool("ruff"), "format", "--check", *TREES)
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_lint_is_clean() -> None:
    r = _run(_tool("ruff"), "check", *TREES)
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy_is_clean() -> None:
    r = _run(sys.executable, "-m", "mypy")
    assert r.returncode == 0, r.stdout + r.stderr


def test_import_layers_hold() -> None:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    if "importlinter" not in cfg.get("tool", {}):
        pytest.skip("no import-linter contracts configured in pyproject.toml")
    r = _run(_tool("lint-imports"))
    assert r.returncode == 0, r.stdout + r.stderr
