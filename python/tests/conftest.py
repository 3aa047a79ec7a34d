"""Shared fixtures: the repository's examples and the `ftafc` command line to compare with."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def cli_path() -> pathlib.Path:
    """The command line built from the same sources (`FTAFC_BIN`, else target/release/ftafc)."""
    p = pathlib.Path(os.environ.get("FTAFC_BIN", ROOT / "target" / "release" / "ftafc"))
    if not p.exists():
        pytest.fail(f"{p}: the ftafc binary is missing; build it with `cargo build --release` "
                    "or set FTAFC_BIN")
    return p


@pytest.fixture(scope="session")
def cli():
    exe = cli_path()

    def run(*args, check=True):
        r = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True)
        if check and r.returncode != 0:
            raise AssertionError(f"ftafc {' '.join(map(str, args))}: exit {r.returncode}\n"
                                 f"{r.stdout}\n{r.stderr}")
        return r

    return run


@pytest.fixture(scope="session")
def example1():
    import ftafc

    return ftafc.load(EXAMPLES / "paper-example-1.toml")
