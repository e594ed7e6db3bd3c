import subprocess
import sys

from equiperceiver import __version__
from equiperceiver.cli import main


def test_help_and_version(capsys):
    assert main([]) == 0
    assert "COMMAND" in capsys.readouterr().out
    out = subprocess.run(
        [sys.executable, "-m", "equiperceiver.cli", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"equiperceiver {__version__}"
    out = subprocess.run(["equiperceiver", "--help"], capture_output=True, text=True, check=True)
    assert "usage: equiperceiver" in out.stdout
