import math

import pytest

from microgrip.errors import InputError
from microgrip.params import (
    PAPER_CASES,
    GripperParams,
    ParameterError,
    Tissue,
    TissueSchedule,
    load_toml,
    paper_case,
)


def test_th2_hat_derived_keeps_symmetry_exact():
    g = GripperParams()
    assert g.u_hat == pytest.approx(g.d - 2 * g.l * math.cos(g.th2_hat), rel=1e-14)
    assert g.th2_hat == pytest.approx(1.437717, abs=1e-6)
    assert g.th4_hat == pytest.approx(math.pi - g.th2_hat)
    assert round(g.th2_hat, 2) == 1.44 and round(g.th4_hat, 2) == 1.70  # Table 1 as printed


@pytest.mark.parametrize("field,value", [("d", -1.0), ("l", float("nan")), ("I2", 0.0), ("k4", float("inf"))])
def test_gripper_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ParameterError, match=f"GripperParams.{field}"):
        GripperParams(**{field: value})


def test_gripper_rejects_impossible_geometry():
    with pytest.raises(ParameterError, match="u_hat"):
        GripperParams(u_hat=6e-4)
    with pytest.raises(ParameterError, match="too short"):
        GripperParams(l=1e-4)


def test_tissue_validation_and_cases():
    with pytest.raises(ParameterError, match="Tissue.c"):
        Tissue(c=-1.0, k=1.0)
    with pytest.raises(ParameterError, match="Tissue.k"):
        Tissue(c=1.0, k="soft")
    assert paper_case(2) == Tissue(8.4e-3, 2.5e-6)
    assert set(PAPER_CASES) == {1, 2, 3}
    with pytest.raises(ParameterError, match="1, 2 or 3"):
        paper_case(4)


def test_schedule_values_switch_at_the_given_time():
    s = TissueSchedule.switch(paper_case(1), paper_case(3), at=0.5)
    c, k = s.values([0.0, 0.4999, 0.5, 1.0])
    assert list(c) == [8.4e-6, 8.4e-6, 8.4e-11, 8.4e-11]
    with pytest.raises(ParameterError, match="increasing"):
        TissueSchedule((0.0, 1.0, 0.5), (paper_case(1),) * 3)


def test_toml_round_trip_and_errors(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text("[gripper]\nl = 1.5e-3\n[tissue]\nc = 1e-5\nk = 1e-3\n")
    g, t = load_toml(f)
    assert g.l == 1.5e-3 and g.d == GripperParams().d and t == Tissue(1e-5, 1e-3)
    f.write_text("[gripper]\nlength = 1.5e-3\n")
    with pytest.raises(InputError, match="unknown key"):
        load_toml(f)
    f.write_text("[gripper\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_toml(f)
    with pytest.raises(InputError, match="no such gripper file"):
        load_toml(tmp_path / "missing.toml")
    for text, needle in (("gripper = 5\n", "must be a table"), ("[tissue]\nc = 1e-5\n", "lacks k"),
                         ("[tissue]\nc = -1.0\nk = 1.0\n", "Tissue.c"), ("[gripper]\nd = 'x'\n", "number")):
        f.write_text(text)
        with pytest.raises(InputError, match=needle):
            load_toml(f)
    with pytest.raises(InputError, match="folder"):
        load_toml(tmp_path)
