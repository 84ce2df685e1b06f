"""README's "Using spiced from other tools": every code block runs as written.

The blocks run in order in one temporary folder standing in for the repository root (it holds a
link to examples/, the only repository path they name), with the virtualenv's `spiced` and
`python` first on PATH; bash blocks through bash, python blocks through python.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from sim.data.store import ScenarioStore

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Using spiced from other tools"
SCENES = 6  # `spiced data generate scenes --n 6` in the first block


def section_blocks() -> list[tuple[str, str]]:
    text = (ROOT / "README.md").read_text()
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    body = text[start:end if end >= 0 else None]
    return re.findall(r"```(bash|python)\n(.*?)```", body, flags=re.S)


def test_the_section_has_the_blocks_it_promises():
    blocks = section_blocks()
    joined = "\n".join(code for _, code in blocks)
    for needed in ("spiced data generate", "pd.read_parquet", "duckdb.sql", "SpicedVectorEnv",
                   "parallel_api_test", "check_env", "examples/cleanrl_ppo.py",
                   "spiced data export", "spiced data import", "EndTogether",
                   "stand_still_action"):
        assert needed in joined, needed


def _run_python(code: str) -> str:
    """Exec a python block in a fresh namespace in this process (one interpreter start for all
    of them), its printed output captured."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "<README block>", "exec"), {"__name__": "__readme__"})
    return out.getvalue()


def test_every_block_runs_as_written(tmp_path, monkeypatch):
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.chdir(tmp_path)
    outputs = []
    for kind, code in section_blocks():
        if kind == "python":
            outputs.append(_run_python(code))
            continue
        proc = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"bash block failed:\n{code}\n{proc.stderr[-2000:]}"
        outputs.append(proc.stdout)
    # What the blocks print is computed from the store they made.
    assert outputs[0].split()[-1] == str(SCENES)
    assert "train" in outputs[1] and outputs[2].split() == [str(SCENES)] * 2
    # The SuperSuit work-around flags every agent both ways at the scene's end.
    assert "True {True}" in [o.strip() for o in outputs]
    assert len(list((tmp_path / "exported").glob("*.json"))) == min(4, _train_count(tmp_path))
    # The example's smoke run (the default suite's run of it): a random baseline, a curve of
    # finite numbers, and a summary.
    ppo = next(o for o in outputs if "random policy:" in o).splitlines()
    curve = [line for line in ppo if line.startswith("iteration ")]
    assert len(curve) == 2048 // (32 * 16)
    summary = json.loads(ppo[-1].removeprefix("summary "))
    assert summary["global_step"] == 2048
    assert np.isfinite([summary["random_return"], summary["final_return"]]).all()


def _train_count(store_parent: Path) -> int:
    return len(ScenarioStore(store_parent / "scenes").ids("train"))
