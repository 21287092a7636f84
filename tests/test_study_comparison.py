"""report.json's ``study_comparison`` and report.md's table: the study's numbers beside pembjax's, the
verdicts and trends judged, the measured seed scatter attached where benchmarks measured it."""

import json

import pytest

from pembjax import study
from pembjax.scenes.reproduce import report, report_md


def _case(s, h, b=0.1, ext=True, E=0.68, **kw):
    return dict(
        s=s,
        b=b,
        h=h,
        external_failure_surface=ext,
        efficacy=E,
        unit_weight=63.5e3,
        theta_deg=75.0,
        k_external=0.6,
        pile_stress_initial=25.3e3,
        pile_stress_final=58.0e3,
        soil_stress_initial=24.9e3,
        soil_stress_final=10.1e3,
        **kw,
    )


def _rows(rep, quantity):
    return [r for r in report.study_comparison(rep) if r["quantity"].startswith(quantity)]


def test_the_studys_verdict_on_and_off_its_grid():
    assert study.study_external_surface(0.32, 0.1, 0.3) == (True, "the study's grid")
    assert study.study_external_surface(0.45, 0.1, 0.3)[0] is False  # h < s - b on the grid
    assert study.study_external_surface(0.65, 0.1, 0.5)[0] is False
    ok, src = study.study_external_surface(0.16, 0.05, 0.2)  # off the grid: the rule
    assert ok is True and "h > s - b" in src


def test_rows_of_case_1a_and_a_case_without_a_surface():
    rep = dict(
        biaxial=dict(size=0.2, friction_angle_deg=23.5), cases=[_case(0.32, 0.4), _case(0.45, 0.3, ext=False, E=0.45)]
    )
    (fa,) = _rows(rep, "friction angle")
    assert fa["study"] == 24.4 and fa["pembjax"] == 23.5 and fa["scatter"] == 0.3
    ext = _rows(rep, "external failure surface")
    assert [(r["study"], r["pembjax"], r["agrees"]) for r in ext] == [(True, True, True), (False, False, True)]
    assert ext[0]["scatter"] == "1 of 3 seeds"  # measured in benchmarks/trapdoor.md (0b)
    assert ext[1]["scatter"] is None  # s = 450, h = 300 mm: one seed only there
    (k,) = _rows(rep, "k along")
    assert k["study"] == 0.48 and k["pembjax"] == 0.6  # only for the case with a surface
    pile, soil = _rows(rep, "pile stress"), _rows(rep, "soil stress")
    assert pile[0]["study"] == "25 -> 60" and pile[0]["pembjax"] == "25.3 -> 58.0"
    assert soil[0]["study"] == "25 -> 9.5" and soil[0]["pembjax"] == "24.9 -> 10.1"
    E = _rows(rep, "efficacy")
    assert E[0]["scatter"] == pytest.approx(0.0100)
    # no pair differs in one of h and s - b only: no trend rows
    assert not _rows(rep, "E increases") and not _rows(rep, "E decreases")


def test_trends_are_judged_when_two_cases_differ_in_one_of_h_and_s_minus_b():
    rep = dict(cases=[_case(0.32, 0.4, E=0.68), _case(0.32, 0.6, E=0.66), _case(0.45, 0.4, ext=False, E=0.51)])
    (up,) = _rows(rep, "E increases")
    assert up["study"] is True and up["pembjax"] is False and up["agrees"] is False
    (down,) = _rows(rep, "E decreases")
    assert down["agrees"] is True
    md = "\n".join(report_md.study_comparison_md(report.study_comparison(rep)))
    assert "## The study beside pembjax" in md and "| E increases with h (same s - b) |" in md and "**no**" in md


def test_a_single_trapdoor_report_and_json():
    rep = dict(biaxial=dict(friction_angle_deg=23.2), cases=[_case(0.16, 0.2, b=0.05, ext=False, E=0.5)])
    rows = report.study_comparison(rep)
    json.dumps(rows, allow_nan=False)
    fa = rows[0]
    assert fa["scatter"] is None and fa["note"] == "sample size not recorded"
    (ext,) = [r for r in rows if r["quantity"] == "external failure surface"]
    assert ext["study"] is True and ext["agrees"] is False and "rule" in ext["note"]
    assert report.study_comparison({}) == [] and report_md.study_comparison_md([]) == []
