"""The `criticality` study in quick mode: its numbers against the library's own checked results."""

import pytest

from shimmy_jax import studies


def test_criticality_study_quick(tmp_path):
    result = studies.get("criticality").run(tmp_path, quick=True)
    crossings = result.findings["standard_crossings"]
    assert [c[2] for c in crossings] == ["supercritical", "supercritical"]
    assert crossings[0][0] == pytest.approx(10.25, abs=1e-2) and crossings[0][1] == pytest.approx(-1.0112e-4, rel=1e-3)
    # l1 = 0 at M_friction = 0.0285 N m (the Bautin point the diagram refines): between the scan's 0.02 and 0.04.
    assert result.findings["friction_subcritical_from_Nm"] == pytest.approx(0.04)
    assert (tmp_path / "criticality_friction.png").read_bytes()[:4] == b"\x89PNG"
    assert "## " not in result.markdown and "subcritical between M_friction = 0.02 and 0.04 N m" in result.markdown
