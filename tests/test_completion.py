"""``python -m rigtwin`` runs the CLI; ``rigtwin completion bash`` completes in a real bash."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "rigtwin", *args], capture_output=True,
                          text=True, env=env, timeout=120, check=False)


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_bash_completion_of_commands_and_options(tmp_path: Path) -> None:
    res = _run("completion", "bash")
    assert res.returncode == 0, res.stderr
    script = tmp_path / "rigtwin.bash"
    script.write_text(res.stdout)
    probe = (f"source {script}\n"
             "complete_line() { COMP_LINE=\"$1\"; read -ra COMP_WORDS <<< \"$1\"; "
             "COMP_CWORD=$((${#COMP_WORDS[@]} - 1)); COMP_POINT=${#COMP_LINE}; "
             "COMPREPLY=(); _shtab_rigtwin; echo \"${COMPREPLY[*]}\"; }\n"
             "complete_line 'rigtwin imp'\ncomplete_line 'rigtwin export x.mcap --fil'\n")
    out = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, timeout=60,
                         check=True).stdout.splitlines()
    assert out == ["import", "--filter"]
    assert _run("--version").stdout.startswith("rigtwin ")
