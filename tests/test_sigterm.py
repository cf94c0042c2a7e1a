"""SIGTERM (a kill, a batch system's time limit) unwinds a command as Ctrl-C does: exit 143 with one line,
no staging folder or temporary file left beside --out, an earlier run's folder untouched."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_sigterm_while_the_log_is_written_leaves_nothing_behind(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text('{"earlier": true}\n')  # an earlier run's results
    # the signal arrives while timeseries.csv is half written in the staging folder (the writer is wrapped so
    # that it sends it, then goes on writing: the handler raises at once)
    script = textwrap.dedent(f"""
        import os, signal, sys
        import rovctl.mission.results as io
        from rovctl.cli import main
        real = io.write_csv

        def write_then_terminated(path, *a, **k):
            with open(path, "w") as fh:
                fh.write("t,x\\n0,")
            os.kill(os.getpid(), signal.SIGTERM)
            return real(path, *a, **k)

        io.write_csv = write_then_terminated
        sys.exit(main(["run", {str(ROOT / "scenarios" / "survey.toml")!r}, "--set", "scenario.duration=2",
                       "--out", {str(out)!r}, "--no-plots", "--quiet"]))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, MPLBACKEND="Agg"))
    assert proc.returncode == 143, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines == ["rovctl run: terminated"], proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no .run.staging-* folder
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]
    assert (out / "metrics.json").read_text() == '{"earlier": true}\n'
