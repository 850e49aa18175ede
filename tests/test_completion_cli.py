"""``rigtwin completion``: the printed bash script really completes, in a real bash."""

from __future__ import annotations

import contextlib
import io
import shutil
import subprocess
from pathlib import Path

import pytest

from rigtwin.cli import COMMANDS, main


@pytest.fixture(scope="module")
def bash_script(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("completion") / "rigtwin.bash"
    out = io.StringIO()  # capsys is function-scoped
    with contextlib.redirect_stdout(out):
        assert main(["completion", "bash"]) == 0
    path.write_text(out.getvalue())
    return path


def _complete(script: Path, *words: str) -> list[str]:
    """COMPREPLY of the script's completion function for the words typed (the last is the one
    being completed)."""
    words_text = " ".join(f"'{w}'" for w in ("rigtwin", *words))
    probe = (f"source {script}; COMP_WORDS=({words_text}); COMP_CWORD={len(words)}; "
             f'_shtab_rigtwin; printf "%s\\n" "${{COMPREPLY[@]}}"')
    done = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    return done.stdout.split()


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
def test_bash_completes_commands_options_and_choices(bash_script: Path) -> None:
    assert set(_complete(bash_script, "")) >= set(COMMANDS)
    assert _complete(bash_script, "rep") == ["replay"]
    assert "--out-dir" in _complete(bash_script, "replay", "--o")
    assert set(_complete(bash_script, "export", "x.mcap", "--format", "")) >= {
        "asc", "blf", "candump", "csv", "mf4"}
    assert set(_complete(bash_script, "completion", "")) == {"bash", "zsh", "tcsh"}


@pytest.mark.parametrize("shell", ["zsh", "tcsh"])
def test_other_shells_get_a_script(shell: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["completion", shell]) == 0
    out = capsys.readouterr().out
    assert "replay" in out and "--out-dir" in out


def test_unknown_shell_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["completion", "fish"]) == 2
    assert "invalid choice" in capsys.readouterr().err
