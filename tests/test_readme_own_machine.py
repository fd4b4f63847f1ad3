"""The README's "Use it on your own machine" commands, run exactly as written (issue 14 item 1).

The commands are parsed out of the section's fenced ``bash`` block (editing the README changes
this test); ``serve``, ``replay``, ``tickets``, ``reproduce`` and ``bench`` are left out (a
server, a network stream, the server's recording, the whole reproduction, the benchmark). They run in a temporary directory holding the
file the ``cp`` line copies, with ``loadtwin`` on ``PATH`` running this tree's package.
Must show: Ē_MvRMS ≤ 2 % at 475 kg on the estimate's JSON.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
SKIP = ("serve", "replay", "tickets", "reproduce", "bench")


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text("utf-8")
    sec = text.split("## Use it on your own machine", 1)[1]
    block = re.search(r"```bash\n(.*?)```", sec, re.S)
    assert block, "no bash block in the README's 'Use it on your own machine' section"
    joined = block.group(1).replace("\\\n", " ")
    cmds = []
    for line in joined.splitlines():
        line = line.split(" #", 1)[0].strip()
        if not line or line.startswith("#"):
            continue
        words = shlex.split(line)
        if words[0] == "loadtwin" and words[1] in SKIP:
            continue
        cmds.append(line)
    return cmds


def test_the_readme_lists_the_own_machine_commands():
    verbs = {shlex.split(c)[1] for c in readme_commands() if c.startswith("loadtwin")}
    assert {"machine", "simulate", "calibrate", "estimate", "zero", "stability", "buckets"} <= verbs
    assert "study" in verbs


def test_readme_own_machine_commands_run_as_written(tmp_path):
    (tmp_path / "src/loadtwin/machine").mkdir(parents=True)
    shutil.copy(ROOT / "src/loadtwin/machine/reference.toml", tmp_path / "src/loadtwin/machine")
    bindir = tmp_path / "bin"
    bindir.mkdir()
    shim = bindir / "loadtwin"
    shim.write_text(
        # as pip writes a console script: guarded, so that a process started by spawn (the
        # study's dask workers) can import it without running the command again
        f"#!{sys.executable}\nimport sys\nfrom loadtwin.cli import main\n"
        'if __name__ == "__main__":\n    sys.exit(main())\n'
    )
    shim.chmod(0o755)
    env = dict(os.environ)
    env["PATH"] = f"{bindir}{os.pathsep}{env['PATH']}"
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    env["LOADTWIN_STUDY_MAX_CELLS"] = "1"  # a study: its first cell (its calibration and one run)
    estimate = None
    for cmd in readme_commands():
        r = subprocess.run(
            cmd, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
        )
        assert r.returncode == 0, f"{cmd}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
        if cmd.startswith("loadtwin estimate") and "--json" in cmd:
            estimate = json.loads(r.stdout)
    study = pd.read_parquet(tmp_path / "study/table.parquet")  # its first cell, computed
    assert len(study) == 1 and study["error"].isna().all() and study["fs_percent"].notna().all()
    assert estimate is not None, "the README has no `loadtwin estimate ... --json`"
    assert estimate["E_mvrms_percent"] is not None
    assert estimate["E_mvrms_percent"] <= 2.0, estimate
