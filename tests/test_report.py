"""nanoctl report: analysis files, report contents, reproducibility, atomic output."""

import dataclasses
import json
import math
import re
from pathlib import Path

import pytest

from nanoctl.cli import main
from nanoctl.report import build as build_mod
from nanoctl.report.build import build_report, report_json, summary_rows, write_report
from nanoctl.report.render import render_html, render_markdown
from nanoctl.report.spec import AnalysisFileError, load_analysis

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "reports" / "default"
# Tolerances of the reproducibility check: relative 1e-6 (the analysis is deterministic on
# one machine, bit for bit, with any BLAS thread count; 1e-6 leaves room for another BLAS
# build) and absolute 1e-18 for quantities that are numerically zero (rest forces ~1e-17 N,
# a defective pole at ~1e-17 1/s).
RTOL, ATOL = 1e-6, 1e-18
# Simulations: event times and extremes to 1e-3 relative (loose on purpose: the simulator's
# accuracy at its default rtol 1e-6 over a 60 s run is 9.5e-7 RMS of range by the README
# benchmark, 1.6e-4 in session 2, and a report made with either is current); integrator step
# counts are not compared (a faster integrator is not a stale report).
SIM_RTOL, SIM_SKIP = 1e-3, {"n_steps", "n_rejected"}
# Passivity indices come from LMI solves: relative 1e-4 (the solver's accuracy in the
# normalised problem); their certificates (storage matrices) are not unique and the LMI
# residual eigenvalues are solver noise, so neither is compared.
LMI_RTOL = 1e-4
LMI_SKIP = {
    "storage_matrix",
    "storage_matrix_normalized",
    "kyp_min_eigenvalue",
    "storage_min_eigenvalue",
}
# Where a maximum is attained (the stability margin's and the disk margin's critical
# frequencies): the value at a flat maximum is determined to rounding (compared at RTOL), its
# location only to about sqrt(eps / curvature) relative; two exact bounded searches on the
# same loop (a modal and a solve-based evaluation of |S - 1/2|) put the AFM-EVM disk margin
# of the adhesion limit at 45.7061 and 45.7036 rad/s (5.4e-5), the free-space stability
# margin at 152684.23 and 152683.85 rad/s (2.5e-6).
PEAK_RTOL = 1e-3
PEAK_KEYS = (".sm_frequency_rad_s", ".disk_margin.frequency_rad_s", ".peak_frequency_rad_s")
WALL_KEYS = {"wall_time_s", "design_time_s", "compute_wall_time_s"}


def _small(tmp_path: Path, extra: str = "") -> Path:
    f = tmp_path / "small.toml"
    f.write_text(
        '[analysis]\nname = "small"\ntitle = "one point"\n'
        'operating_points = ["contact"]\npassivity = false\n' + extra
    )
    return f


def _disk_range_condition(d):
    """Relative condition number of a disk margin's gain range (low, high) as a function of
    alpha, d low/low = kappa d alpha/alpha: kappa = alpha ((1 - s)/|2 - alpha (1 - s)| +
    (1 + s)/|2 + alpha (1 + s)|) for low (s the skew; the signs swap for high). It grows
    without bound as alpha (1 - s) -> 2: the free-space AFM-EVM loop's alpha 1.9999952 gives
    kappa ~ 4e5, so its gain range moves 1e-6 when alpha moves 2.3e-12."""
    try:
        a, s = float(d["alpha"]), float(d.get("skew", 0.0))
    except (KeyError, TypeError, ValueError):
        return 1.0
    if not math.isfinite(a):
        return 1.0
    lo = (1 - s) / max(abs(2 - a * (1 - s)), 1e-300) + (1 + s) / max(abs(2 + a * (1 + s)), 1e-300)
    hi = (1 - s) / max(abs(2 + a * (1 - s)), 1e-300) + (1 + s) / max(abs(2 - a * (1 + s)), 1e-300)
    return max(1.0, a * lo, a * hi)


def _diff(a, b, path="", out=None, scale=1.0):
    out = [] if out is None else out
    sim = path.startswith(".simulations")
    lmi = ".passivity." in path
    rtol = (SIM_RTOL if sim else (LMI_RTOL if lmi else RTOL)) * scale
    if path.endswith(PEAK_KEYS):
        rtol = PEAK_RTOL
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            out.append(f"{path}: keys {sorted(set(a) ^ set(b))}")
        # a disk margin's gain range is a function of alpha (compared at RTOL) that can be
        # ill conditioned: compared at RTOL times its condition number
        kappa = _disk_range_condition(a) if "gain_range" in a else 1.0
        for k in set(a) & set(b):
            if not ((sim and k in SIM_SKIP) or (lmi and k in LMI_SKIP)):
                sub = kappa if k in ("gain_range", "gain_margin_db") else 1.0
                _diff(a[k], b[k], f"{path}.{k}", out, scale * sub)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} != {len(b)}")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            _diff(x, y, f"{path}[{i}]", out, scale)
    elif (
        isinstance(a, float | int)
        and isinstance(b, float | int)
        and not isinstance(a, bool)
        and not isinstance(b, bool)
    ):
        if not (abs(a - b) <= rtol * max(abs(a), abs(b)) or abs(a - b) <= ATOL):
            out.append(f"{path}: {a!r} != {b!r}")
    elif a != b:
        out.append(f"{path}: {a!r} != {b!r}")
    return out


def _keys(x):
    if isinstance(x, dict):
        for k, v in x.items():
            yield k
            yield from _keys(v)
    elif isinstance(x, list):
        for v in x:
            yield from _keys(v)


# ----------------------------------------------------------------------------- the file format
@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ('[analysis]\nname = "x"\nrtws = "fast"\n', "analysis.rtws = 'fast'"),
        ('[analysis]\noperating_points = ["moon"]\n', "analysis.operating_points[0] = 'moon'"),
        ('[analysis]\npassivity = "yes"\n', "analysis.passivity = 'yes': expected true or false"),
        ("[analysis]\nname = 3\n", "analysis.name = 3: expected a string"),
        ('[analysys]\nname = "x"\n', "analysys: unknown key"),
        ('[[simulations]]\nscenario = "nope.toml"\n', "simulations[0].scenario = 'nope.toml'"),
        ('[[simulations]]\nscenrio = "x.toml"\n', "simulations[0].scenrio: unknown key"),
        ("[params]\ncantilever = { mass_kg = -1.0 }\n", "cantilever.mass_kg = -1"),
        ("[force_distance]\npiezo_min_m = 1e-9\npiezo_max_m = 0.0\n", "must be below"),
        ('[[designs]]\nname = "a"\nconfig = "none.toml"\n', "designs[0].config"),
        ('[[operating_points_custom]]\nbranch = "free"\n', "exactly one of x_ref, gap_m"),
        ("[analysis\n", "malformed TOML"),
    ],
)
def test_bad_analysis_file_names_file_key_and_expectation(tmp_path, body, needle):
    f = tmp_path / "a.toml"
    f.write_text(body)
    with pytest.raises(AnalysisFileError) as exc:
        load_analysis(f)
    assert needle in str(exc.value) and str(f) in str(exc.value)


def test_default_analysis_file():
    spec = load_analysis(ROOT / "analyses" / "default.toml")
    assert spec.operating_points == ("free_space", "near_surface", "contact", "adhesion_limit")
    assert [Path(s.scenario).name for s in spec.simulations] == [
        "approach_withdrawal.toml",
        "withdrawal.toml",
    ]
    assert spec.params == spec.params.default()


# ----------------------------------------------------------------------------- small report
def test_small_report_end_to_end(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["report", str(_small(tmp_path)), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "one point:" in printed and "wrote" in printed
    assert "0 fail" in printed and "for information" in printed
    for name in (
        "report.json",
        "report.md",
        "report.html",
        "timings.json",
        "figures/force_distance.svg",
        "figures/bode.svg",
        "figures/nyquist.svg",
        "figures/pole_map.svg",
    ):
        assert (out / name).is_file(), name
    text = (out / "report.json").read_text()
    data = json.loads(text)  # strict JSON: json.loads would accept NaN, so check the text
    assert not re.search(r"\b(NaN|Infinity)\b", text)
    assert WALL_KEYS.isdisjoint(set(_keys(data)))
    assert "analyze" in json.loads((out / "timings.json").read_text())
    assert set(data["versions"]) >= {"nanoctl", "numpy", "scipy", "control", "cvxpy", "clarabel"}
    assert len(data["parameters"]) > 50 and all(p["source"] for p in data["parameters"])
    assert data["summary"]["rows"] == summary_rows(data)
    html = (out / "report.html").read_text()
    assert html.count('<svg class="figure"') == 4
    # self-contained: no script, stylesheet or image fetched from anywhere
    assert not re.search(r"<(script|link|img|iframe)\b", html)
    assert not re.search(r'(src|href)="(https?:)?//', html)
    ids = re.findall(r'\bid="([^"]+)"', html)
    assert len(ids) == len(set(ids))  # figure ids made unique
    md = (out / "report.md").read_text()
    assert md.startswith("# Stability report: one point")
    assert "| contact | sampled passivity, with user | PASS |" in md
    assert "![force-distance](figures/force_distance.svg)" in md


def test_summary_marks_failures_and_undetermined():
    data = json.loads((COMMITTED / "report.json").read_text())
    rows = {(r["operating_point"], r["item"]): r for r in summary_rows(data)}
    # the device alone cannot make the 20 kN/m virtual spring passive at 1 kHz (Colgate:
    # b > K T / 2 = 10 N s/m, the FFGD has 2.32): a diagnostic; with the hand's 1000 N s/m
    # it must be, and it is
    assert rows[("contact", "sampled passivity, device alone")]["verdict"] == "info"
    assert rows[("contact", "sampled passivity, device alone")]["value"].startswith("not")
    assert rows[("contact", "sampled passivity, with user")]["verdict"] == "pass"
    # out of contact the port without the user is unstable: information, not a failure
    assert rows[("free_space", "user-port passivity (user removed)")]["verdict"] == "info"
    assert rows[("contact", "user-port passivity (user removed)")]["verdict"] == "pass"
    changed = json.loads(json.dumps(data))
    changed["operating_points"]["contact"]["passivity"]["is_passive"] = None
    changed["operating_points"]["contact"]["sampled_passivity_with_user"]["is_passive"] = False
    r2 = {(r["operating_point"], r["item"]): r for r in summary_rows(changed)}
    assert r2[("contact", "user-port passivity (user removed)")]["verdict"] == "undetermined"
    assert r2[("contact", "sampled passivity, with user")]["verdict"] == "fail"


# ----------------------------------------------------------------------------- atomic output
def test_failure_half_way_leaves_no_half_written_report(tmp_path, monkeypatch):
    spec = dataclasses.replace(load_analysis(_small(tmp_path)), passivity=False)
    rep = build_report(spec, figures=False)
    out = tmp_path / "r"
    write_report(rep, out)
    before = (out / "report.json").read_text()

    def boom(_report):
        raise RuntimeError("renderer failed")

    import nanoctl.report.render as render

    monkeypatch.setattr(render, "render_html", boom)
    with pytest.raises(RuntimeError):
        write_report(dataclasses.replace(rep, data={**rep.data, "format_version": 99}), out)
    assert (out / "report.json").read_text() == before  # the old report is intact
    with pytest.raises(RuntimeError):
        write_report(rep, tmp_path / "new")
    assert not (tmp_path / "new").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_unwritable_output_exits_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["report", str(_small(tmp_path)), "--out", str(blocker / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--out" in err and str(blocker / "r") in err


# ----------------------------------------------------------------------------- committed reports
def test_every_analysis_has_a_committed_report():
    for f in (ROOT / "analyses").glob("*.toml"):
        text = f.read_text()
        if "[analysis]" in text:
            name = load_analysis(f).name
            assert (ROOT / "reports" / name / "report.json").is_file(), f


@pytest.mark.slow
def test_committed_default_report_is_current(tmp_path):
    """Regenerates reports/default/ and compares report.json within RTOL/ATOL."""
    spec = load_analysis(ROOT / "analyses" / "default.toml")
    new = json.loads(report_json(build_report(spec)))
    old = json.loads((COMMITTED / "report.json").read_text())
    problems = _diff(new, old)
    assert problems == [], (
        "reports/default/report.json is not current (run `nanoctl "
        "report`):\n" + "\n".join(problems[:30])
    )
    assert math.isfinite(new["chain"]["rtws_sample_period_s"])
    assert set(new["simulations"]) == {"approach_withdrawal", "withdrawal"}
    snap = [e for e in new["simulations"]["withdrawal"]["events"] if e["kind"] == "snap_off"]
    assert snap and snap[0]["time_s"] == pytest.approx(40.29, abs=0.05)  # README, Fig. 9


def test_build_keeps_wall_times_out_of_the_data():
    assert build_mod._strict({"a": 1.0, "wall_time_s": 2.0, "b": [{"design_time_s": 1}]}) == {
        "a": 1.0,
        "b": [{}],
    }
    assert build_mod._strict({"x": float("inf"), "y": float("nan")}) == {"x": "inf", "y": "nan"}


def _fake_design() -> dict:
    # the shape of AdmittanceDesign.to_dict() and VerificationResult.to_dict()
    t = {
        "name": "decay_rate",
        "target": 0.05,
        "achieved": 0.0936,
        "unit": "1/s",
        "kind": ">=",
        "met": True,
        "margin": 0.04,
        "where": "vertex 2",
    }
    tb = {**t, "achieved": 0.01, "met": False, "where": "vertex 5"}
    return {
        "kind": "admittance",
        "config_file": "admittance.toml",
        "design": {"evaluation": {"passed": True, "targets": {"decay_rate": t}}},
        "baseline": {"evaluation": {"passed": False, "targets": {"decay_rate": tb}}},
        "verification": {
            "passed": False,
            "failing": ["settling"],
            "criteria": {
                "settling": {
                    "name": "settling",
                    "value": 0.7,
                    "limit": 0.5,
                    "unit": "s",
                    "passed": False,
                    "where": "vertex 1",
                }
            },
        },
    }


def test_designs_in_summary_and_pages():
    data = json.loads((COMMITTED / "report.json").read_text())
    data["designs"] = {"adm": _fake_design()}
    rows = {(r["operating_point"], r["item"]): r for r in summary_rows(data)}
    assert rows[("design adm", "nonlinear verification")]["verdict"] == "fail"
    assert "settling" in rows[("design adm", "nonlinear verification")]["value"]
    assert rows[("design adm", "target decay_rate")]["verdict"] == "pass"
    data["summary"] = {"rows": summary_rows(data), "n_pass": 0, "n_fail": 1, "n_undetermined": 0}
    rep = build_mod.Report(data=data)
    md = render_markdown(rep)
    assert "| decay_rate | >= 0.05 1/s | 0.0936 (met; vertex 2) | 0.01 (NOT met; vertex 5) |" in md
    assert "Nonlinear verification: FAILED" in md and "| settling | 0.7 | 0.5 | s | FAIL |" in md
    assert "Nonlinear verification: FAILED" in render_html(rep)


@pytest.mark.slow
def test_report_with_an_admittance_design(tmp_path):
    """[[designs]] runs nanoctl.synthesis.admittance.design_admittance (verification off:
    it takes minutes) and reports its targets."""
    cfg = ROOT / "analyses" / "admittance.toml"
    f = _small(tmp_path, f'\n[[designs]]\nname = "adm"\nconfig = "{cfg}"\n')
    rep = build_report(load_analysis(f), figures=False)
    des = rep.data["designs"]["adm"]
    assert des["config_file"] == "admittance.toml" and "verification" not in des
    assert any(r["item"].startswith("target ") for r in rep.data["summary"]["rows"])
    assert any(k.startswith("designs.adm") for k in rep.timings_s)
    assert WALL_KEYS.isdisjoint(set(_keys(rep.data)))


# ----------------------------------------------------------------------------- sweep section
def test_report_includes_a_named_sweep(tmp_path):
    """An analysis that names a finished sweep ([sweep] results = DIR) gets its threshold
    probabilities with their intervals in report.json and in both renderings."""
    root = Path(__file__).resolve().parents[1]
    sweep_dir = root / "reports" / "robustness"
    summary = json.loads((sweep_dir / "summary.json").read_text())
    path = _small(tmp_path, f'\n[sweep]\nresults = "{sweep_dir.as_posix()}"\n')
    spec = dataclasses.replace(load_analysis(path), passivity=False)
    rep = build_report(spec, figures=False)
    sw = rep.data["sweep"]
    assert sw["n_samples"] == summary["n_samples"]
    assert [t["probability"] for t in sw["thresholds"]] == [
        t["probability"] for t in summary["thresholds"]
    ]
    assert "## Robustness sweep" in render_markdown(rep)
    assert "<h2>Robustness sweep</h2>" in render_html(rep)
    bad = _small(tmp_path, '\n[sweep]\nresults = "no_such_dir"\n')
    with pytest.raises(AnalysisFileError, match=r"sweep\.results.*summary\.json"):
        load_analysis(bad)
