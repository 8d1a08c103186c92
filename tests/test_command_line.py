"""The command line: every command's help without torch; settings errors named by their flags."""
import subprocess
import sys

import pytest

from helpers import REPO
from engine.cli import COMMANDS
from engine.settings import ReconstructSettings, SettingError

# Runs the command line as ``python -m engine`` does, then says whether torch was imported.
HELP_SCRIPT = """
import runpy, sys
sys.argv = ['engine', *sys.argv[1:]]
try:
    runpy.run_module('engine', run_name='__main__')
except SystemExit as exit:
    print('exit', exit.code, 'torch imported:', 'torch' in sys.modules, file=sys.stderr)
"""


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_every_help_exits_0_without_importing_torch(command):
    args = ["--help"] if command is None else [command, "--help"]
    done = subprocess.run([sys.executable, "-c", HELP_SCRIPT, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert done.stderr.strip().splitlines()[-1] == "exit 0 torch imported: False", done.stderr
    assert "usage: python -m engine" in done.stdout
    if command is None:
        assert all(name in done.stdout for name in COMMANDS)


def test_a_setting_error_names_the_setting_in_the_library_and_its_flag_on_the_command_line(tmp_path):
    with pytest.raises(SettingError, match="^points must be at least 16, not 3$") as raised:
        ReconstructSettings(points=3)
    assert raised.value.setting == "points"
    done = subprocess.run([sys.executable, "-m", "engine", "reconstruct", "image.jpg", "--points", "3", "--out",
                           str(tmp_path / "out.ply")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.strip() == "error: --points must be at least 16, not 3"
