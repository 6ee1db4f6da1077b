"""``station --help`` stays fast: building the parser imports no numpy, scipy, drivers or engine."""

from __future__ import annotations

import subprocess
import sys

import pytest

from station.cli import SUBCOMMANDS, main

HEAVY = ("numpy", "scipy", "drivers", "station.calibration", "pyarrow", "fastapi", "serial")


def test_help_imports_only_the_standard_library() -> None:
    code = (
        "import sys\n"
        "from station.cli import build_parser\n"
        "build_parser().format_help()\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_station_help_in_a_real_process_lists_commands_and_exit_codes() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "station", "--help"], capture_output=True, text=True, check=True
    )
    for name in SUBCOMMANDS:
        assert name in out.stdout
    assert "exit codes:" in out.stdout and "--accept-flags" in out.stdout


@pytest.mark.parametrize(
    "cmd",
    [[c] for c in SUBCOMMANDS]
    + [["simulate", s] for s in ("recording", "mavlink", "can", "serial")],
)
def test_every_subcommand_help_still_works(cmd, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    assert "usage: station" in capsys.readouterr().out


def test_typed_errors_still_end_in_one_line(tmp_path, capsys) -> None:
    assert main(["calibrate", str(tmp_path / "missing.csv")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("station calibrate: error:") and err.count("\n") == 1


def test_a_named_command_registers_only_its_own_parser() -> None:
    # station calibrate imports no other command's module (start-up of the whole process)
    code = (
        "import sys\n"
        "from station.cli import main\n"
        "try:\n    main(['calibrate', '--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('station.cli.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "['station.cli.calibrate']", out.stdout
