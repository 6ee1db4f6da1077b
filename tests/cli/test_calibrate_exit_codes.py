"""``station calibrate`` exit codes: 0 ok, 2 refused, 3 error-level flags (record not
written unless --accept-flags); through main() and one real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from station.cli import EXIT_ERROR, EXIT_FLAGGED, main
from station.recordings import write_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "calibration"))
from obs_helpers import FACES, planar, session, xy_turns_session


@pytest.fixture(scope="module")
def flagged_csv(tmp_path_factory) -> Path:
    """Counts, never turned about z: the gyro z scale cannot be determined and the
    raw unit has no nominal to hold it at — an error-level flag."""
    t, a, g, _ = xy_turns_session(1, units="counts")
    path = tmp_path_factory.mktemp("flag") / "noz.csv"
    write_csv(path, t, a, g)
    return path


def test_error_flags_exit_3_and_the_record_is_not_written(flagged_csv, tmp_path, capsys):
    out = tmp_path / "rec.json"
    rc = main(["calibrate", str(flagged_csv), "-o", str(out)])
    stdout, stderr = capsys.readouterr()
    assert rc == EXIT_FLAGGED == 3
    assert not out.exists()
    assert "[error]" in stdout and "Record NOT written" in stdout and "--accept-flags" in stdout
    assert "gyro_unobservable" in stderr and "exit 3" in stderr and "Traceback" not in stderr


def test_accept_flags_writes_the_record_and_exits_0(flagged_csv, tmp_path, capsys):
    out = tmp_path / "rec.json"
    rc = main(["calibrate", str(flagged_csv), "-o", str(out), "--accept-flags"])
    capsys.readouterr()
    assert rc == 0
    rec = json.loads(out.read_text())
    assert rec["quality"]["error_flags_accepted"] is True
    assert any(f["severity"] == "error" for f in rec["quality"]["flags"])


def test_json_output_still_prints_the_flagged_record(flagged_csv, capsys):
    rc = main(["calibrate", str(flagged_csv), "--json"])
    out = capsys.readouterr().out
    assert rc == 3 and json.loads(out)["quality"]["error_flags_accepted"] is False


def test_a_clean_fit_exits_0_with_no_error_flags_accepted(tmp_path, capsys):
    t, a, g, _ = session(np.vstack([FACES, FACES]), seed=3)  # each face twice, exactly
    path = tmp_path / "faces.csv"
    write_csv(path, t, a, g)
    out = tmp_path / "faces.json"
    assert main(["calibrate", str(path), "-o", str(out)]) == 0
    stdout = capsys.readouterr().out
    rec = json.loads(out.read_text())
    assert rec["quality"]["error_flags_accepted"] is False
    # the smaller model is an honest result, not an error: exit 0, said in the summary
    assert rec["model_used"]["accelerometer"] == "scale_bias"
    assert "Held: accelerometer misalignment a_yz, a_zy, a_zx at 0" in stdout
    assert "held (not determined by the poses)" in stdout


def test_planar_session_is_refused_with_exit_2_naming_the_poses(tmp_path, capsys):
    t, a, g, _ = session(planar(14), seed=6)
    path = tmp_path / "planar.csv"
    write_csv(path, t, a, g)
    rc = main(["calibrate", str(path), "-o", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert rc == EXIT_ERROR == 2 and not (tmp_path / "p.json").exists()
    assert err.count("\n") == 1 and "no still pose had x pointing up" in err


def test_real_subprocess_exit_codes(flagged_csv, tmp_path):
    cmd = [sys.executable, "-m", "station", "calibrate", str(flagged_csv), "-q"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert "gyro_unobservable" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([*cmd, "--accept-flags"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_help_documents_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    out = capsys.readouterr().out
    assert "exit codes:" in out and "--accept-flags" in out and "--rate HZ" in out
