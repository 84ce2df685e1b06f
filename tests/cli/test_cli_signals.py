"""SIGTERM (`kill`, a scheduler's preemption) cleans up as Ctrl-C does: a long command stopped
half-way leaves no temporary output, says "terminated" and exits 143 (130 for SIGINT)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

from tests.paths import ROOT


@pytest.mark.parametrize("sig, code, line", [(signal.SIGTERM, 143, "terminated"),
                                             (signal.SIGINT, 130, None)])
def test_a_signal_mid_generate_leaves_no_temporary(tmp_path, sig, code, line):
    """The process signals itself while the third scene is counted: the store's hidden
    temporary folder exists then, and must be gone after."""
    out = tmp_path / "gen"
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(ROOT)!r})
        import sim.data.store as store
        from spiced_cli.app import run
        real, seen = store.scenario_counts, []
        def counting(s):
            seen.append(s)
            if len(seen) == 3:
                assert any(p.name.startswith(".gen.tmp-") for p in os.scandir({str(tmp_path)!r}))
                os.kill(os.getpid(), {int(sig)})
            return real(s)
        store.scenario_counts = counting
        sys.exit(run(["data", "generate", {str(out)!r}, "--n", "6", "--family", "straight"]))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == code, proc.stderr
    assert line is None or proc.stderr.strip().splitlines()[-1] == line, proc.stderr
    assert list(tmp_path.iterdir()) == []
