"""The quickstart example runs, with or without matplotlib."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_quickstart(tmp_path):
    fig = tmp_path / "z1.png"
    r = subprocess.run([sys.executable, str(ROOT / "python" / "examples" / "quickstart.py"),
                        "--out", str(fig)], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "paper-example-1: completed, funnel held: True" in r.stdout
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "matplotlib is not installed" in r.stdout
    else:
        assert fig.stat().st_size > 10_000 and f"wrote {fig}" in r.stdout
