"""The main job: `shimmy-jax reproduce --quick` runs every study and writes the report."""

import json

import pytest

from shimmy_jax import studies
from shimmy_jax.cli import main


@pytest.mark.slow  # about 100 s here: the default run stays under 10 minutes; .ci/run runs it with the slow set
def test_reproduce_quick_writes_report_and_figures(tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    report = (out / "report.md").read_text()
    for name in studies.available():
        mod = studies.get(name)
        assert f"## {mod.TITLE}" in report
    # Every figure the report links exists and is a real PNG.
    linked = [line.split("(")[1].rstrip(")") for line in report.splitlines() if line.startswith("![")]
    assert linked
    for f in linked:
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "The paper's conclusions (Section 5), checked" in report
    assert "| 1. The critical velocity region widens when M_s increases. |" in report
    # Refuses to overwrite without --force.
    assert main(["reproduce", "--quick", "--only", "time_responses", "--out", str(out), "--no-progress"]) == 2
    assert "--force" in capsys.readouterr().err


def test_cycles_command_json(tmp_path, capsys):
    rc = main(["cycles", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--json",
               "--max-points", "30", "--out", str(tmp_path / "c")])
    assert rc == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"hopf_speeds_mps", "branches"}
    assert len(obj["hopf_speeds_mps"]) == 2 and abs(obj["hopf_speeds_mps"][0] - 10.25) < 0.01
    br = obj["branches"][0]
    assert set(br) == {"speed_mps", "amplitude_rad", "period_s", "stable", "parameter", "folds", "segments",
                       "period_doublings", "end_reasons"}
    assert br["folds"] == [] and len(br["segments"]) == 1 and br["segments"][0]["stable"]
    assert len(br["speed_mps"]) == len(br["amplitude_rad"]) == len(br["stable"]) <= 30
    assert max(br["amplitude_rad"]) > 0.1 and all(br["stable"])
    assert (tmp_path / "c" / "bifurcation.png").exists()


def test_cycles_command_stable_gear(capsys):
    assert main(["cycles", "--v-max", "60"]) == 0
    assert "no Hopf point" in capsys.readouterr().out
