"""The README's Python blocks run verbatim, each in a fresh interpreter, as a new user would paste them."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_readme_has_its_python_blocks():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_block_runs_verbatim_in_a_fresh_interpreter(k, tmp_path):
    env = dict(os.environ, CAMFIT_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("CAMFIT_NO_CACHE", None)   # as a user gets it: the persistent cache on, here in a fresh folder
    done = subprocess.run([sys.executable, "-c", BLOCKS[k]], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=600)
    assert done.returncode == 0, f"README block {k + 1} failed:\n{done.stderr[-2000:]}"
