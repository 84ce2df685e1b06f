"""Running the `spiced` command line in a subprocess, exactly as a user does."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def spiced(*args: str, timeout_s: float = 300) -> subprocess.CompletedProcess:
    """Run `spiced ARGS...` with this interpreter; returns the finished process (text output)."""
    return subprocess.run([sys.executable, "-m", "spiced_cli", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=timeout_s)


def assert_clean_error(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    """Exit code 1, one line on stderr starting with `error:` and naming the fragments."""
    assert proc.returncode == 1, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


def tree_digest(path: Path) -> dict[str, str]:
    """Content hash of every file under `path` (to show a failed command changed nothing)."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}
