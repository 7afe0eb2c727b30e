import cv2
import pytest

from pipeline.cli import main
from pipeline.io import load_ground_truth, open_recording


@pytest.fixture(autouse=True)
def _no_env_model(monkeypatch):
    monkeypatch.delenv("FACERECON_ICT_DIR", raising=False)


def test_synth_and_preview_end_to_end(tmp_path, capsys):
    out = tmp_path / "rec"
    rc = main(
        [
            "synth",
            "--out",
            str(out),
            "--frames",
            "3",
            "--distance",
            "2.5",
            "--seed",
            "1",
            "--preview",
            str(tmp_path / "sheet.png"),
            "-q",
        ]
    )
    assert rc == 0
    rec = open_recording(out)
    gt = load_ground_truth(out)
    assert len(rec) == 3 and gt.meta["distance_m"] == 2.5 and gt.meta["model"]["procedural"]
    assert (out / "config.yaml").is_file()
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet is not None and sheet.shape[0] > 3 * 200
    rc = main(["preview", str(out), "--out", str(tmp_path / "p2.png"), "--frames", "2", "-q"])
    assert rc == 0 and (tmp_path / "p2.config.yaml").is_file()


def test_cli_errors_are_messages_not_tracebacks(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path / "x"), "--set", "synth.bogus=1", "-q"]) == 2
    assert "unknown config key" in capsys.readouterr().err
    assert main(["synth", "--out", str(tmp_path / "x"), "--distance", "9", "-q"]) == 2
    assert "sensor's range" in capsys.readouterr().err
    assert main(["preview", str(tmp_path / "missing"), "--out", str(tmp_path / "p.png")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["synth", "--out", str(tmp_path / "y"), "--ict-dir", str(tmp_path), "-q"]) == 2
    assert "FACERECON_ICT_DIR" in capsys.readouterr().err
