"""The Section 7 experiment scripts: ``experiments/_common.py``, ``eval_leave_*.py``, ``run_all.py``.

No solve runs here (the evaluations take minutes; ``run_all.py --quick`` is the end-to-end
check). The REPORT writer and the claim checks run on small fabricated evaluation JSON (the
numbers are made up for the test, the scripts never contain any); run_all's orchestration runs
stand-in subprocesses that copy such JSON into place or fail; the evaluation scripts' argument
errors and the reuse of records run on a one-trial database imported from ``../shared/data``
(skipped when that folder is absent).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

import pytest

from conftest import DATA

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXPERIMENTS))

import _common as C  # noqa: E402
import eval_leave_trial_out  # noqa: E402
import run_all as RA  # noqa: E402
from ddid_jax.evaluation import protocols as P  # noqa: E402
from ddid_jax.evaluation.metrics import METRIC_KEYS  # noqa: E402

TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
WALKS = ("A/s1/walk1", "B/s2/walk1")
RUNS = ("C/s3/run1",)


# ------------------------------------------------------------------------------------------------
# Fabricated inputs
# ------------------------------------------------------------------------------------------------
def fake_eval(protocol: str, scores: dict[str, dict[str, dict[str, float]]], db: str = "db.h5") -> dict:
    """An evaluation JSON: ``scores[method][category] = {metric: value}`` (others get 1.0)."""
    cats = {"walk": WALKS, "run": RUNS}
    trials = [t for c in ("walk", "run") for t in cats[c]]
    methods = {}
    for m, by_cat in scores.items():
        per = {}
        for c, vals in by_cat.items():
            for t in cats[c]:
                per[t] = {"category": c, **{k: 1.0 for k in METRIC_KEYS}, **vals, "compile_s": 0.0, "solve_s": 0.1}
        methods[m] = {"per_trial": per, **P.summarize(per)}
    return {"protocol": protocol, "labels": "ground-truth", "reference_torques": "same-model", "db": db, "test_db": None, "trials": trials,
            "complete": True, "methods": methods, "command": f"fake {protocol}"}


def both(grf: float, cop: float) -> dict[str, dict[str, float]]:
    return {"walk": {"grf_err_n_per_kg": grf, "cop_err_cm": cop}, "run": {"grf_err_n_per_kg": grf, "cop_err_cm": cop}}


def fake_heavy(d_change: float, p_change: float, expect: float, body: str = "hand_l") -> dict:
    def rec(change):
        return {"unloaded": {"stance_r_n_m_per_kg": 0.7, "stance_l_n_m_per_kg": 0.75, "asymmetry_r_minus_l": -0.05},
                "loaded": {"stance_r_n_m_per_kg": 0.7 + change, "stance_l_n_m_per_kg": 0.75, "asymmetry_r_minus_l": -0.05 + change},
                "change_r": change, "change_l": 0.0, "change_asymmetry": change}

    return {"trial": "A/s1/walk1", "load_kg": 5.0, "body": body, "command": "fake heavy",
            "methods": {"ddid": rec(d_change), "prior-only": rec(p_change)},
            "quasi_static_change": {"stance_r_n_m_per_kg": expect / 2, "stance_l_n_m_per_kg": -expect / 2,
                                    "asymmetry_r_minus_l": expect},
            "measured": {"stance_r_n_m_per_kg": 0.66, "stance_l_n_m_per_kg": 0.8}}


def put(results: Path, name: str, doc: dict) -> Path:
    s = RA.BY_NAME[name]
    p = s.json_path(results)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc))
    return p


def meta(**kw):
    return {"command": "python experiments/run_all.py --test", "commit": "0" * 40, "db": "db.h5", "budget_s": 1800.0,
            "started": 0.0, "build": [], "complete": True, **kw}


# ------------------------------------------------------------------------------------------------
# REPORT.md
# ------------------------------------------------------------------------------------------------
def test_report_tables_claims_and_figures(tmp_path):
    lso = fake_eval("leave-subject-out", {
        "ddid": both(0.3, 2.0), "ko-badler": both(0.9, 7.0), "spacetime": both(0.5, 3.0),
        "physics-only": both(0.35, 2.5), "prior-only": both(1.1, 2.1), "global-pca": both(0.31, 2.2)})
    # spacetime beats ddid on running GRF: the headline claim must say so plainly
    lso_run = fake_eval("leave-subject-out", {"spacetime": {"run": {"grf_err_n_per_kg": 0.2, "cop_err_cm": 3.0}}})
    lso["methods"]["spacetime"]["per_trial"].update(lso_run["methods"]["spacetime"]["per_trial"])
    lso["methods"]["spacetime"].update(P.summarize(lso["methods"]["spacetime"]["per_trial"]))
    put(tmp_path, "leave_subject_out", lso)
    put(tmp_path, "leave_trial_out", fake_eval("leave-trial-out", {"ddid": both(0.25, 1.9), "ko-badler": both(0.9, 7.0)}))
    put(tmp_path, "heavy_object", fake_heavy(0.04, -0.02, 0.3))  # loaded: R 0.74 < L 0.75
    from ddid_jax.evaluation.report import figure_name

    fig = RA.BY_NAME["leave_subject_out"].out_dir(tmp_path) / figure_name(WALKS[0])
    fig.write_bytes(b"png")
    (tmp_path / "heavy_object.png").write_bytes(b"png")
    runs = {"leave_subject_out": RA.Run("leave_subject_out", "ok", wall_s=600.0),
            "leave_trial_out": RA.Run("leave_trial_out", "ok", wall_s=300.0)}
    report = RA.write_report(tmp_path / "REPORT.md", tmp_path, runs, meta())
    text = report.read_text()

    # headline: numbers read from the JSON
    assert "| walking | ddid | 0.3 | 2 |" in text and "| running | spacetime | 0.2 | 3 |" in text
    # claims: the failing comparison is named, marked, and makes the claim fail
    line = next(l for l in text.splitlines() if l.startswith("- **7.3.1:"))
    assert "**does not hold (1 of 8 measured comparisons fail)**" in line
    assert "running, GRF err: ddid 0.3 ≥ spacetime 0.2 N/kg (ddid 50 % higher) — **does not hold**" in text
    assert "walking, GRF err: ddid 0.3 < ko-badler 0.9 N/kg (ddid 67 % lower) — holds" in text
    assert next(l for l in text.splitlines() if l.startswith("- **7.4 prior term:")).endswith("— holds.")
    # prior-only has a lower COP but the physical-term claim is about GRF and root residual
    assert "7.4 physical term" in text
    # no spacetime in leave-trial-out: said so, the rest still checked
    assert "walking, GRF err: spacetime not run" in text
    assert next(l for l in text.splitlines() if l.startswith("- **7.2.3:")).endswith("— not run.")
    # leave-category-out never ran
    assert "no JSON at" in text and "7.3.2 near" in text
    # heavy object: the response holds, the absolute statement does not (fabricated L > R stays)
    assert next(l for l in text.splitlines() if l.startswith("- **7.4 heavy object (Fig. 9):")).endswith("— holds.")
    assert "**does not hold" in next(l for l in text.splitlines() if "Fig. 9), absolute" in l)
    # per-script tables: methods x categories x every DESIGN.md metric
    assert "### walking (walk; 2 trial(s))" in text and "### running (run; 1 trial(s))" in text
    assert "| global-pca | 0.31 |" in text and "friction viol." in text and "s/frame" in text
    assert "| quasi-static mechanics | 0.15 | -0.15 | 0.3 |" in text
    # figures linked relative to the report; time and total; command and commit
    assert f"]({fig.relative_to(tmp_path)})" in text and "](heavy_object.png)" in text
    assert "Total: 15.0 min; budget 30.0 min: within it." in text
    assert "python experiments/run_all.py --test" in text and "0" * 40 in text
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # atomic write left no temporary


def test_report_when_everything_holds_and_spacetime_missing(tmp_path):
    put(tmp_path, "leave_subject_out", fake_eval("leave-subject-out", {"ddid": both(0.3, 2.0), "ko-badler": both(0.9, 7.0)}))
    text = RA.write_report(tmp_path / "R.md", tmp_path, {}, meta(quick=True)).read_text()
    assert "| walking | spacetime | not run |" in text and "| running | spacetime | not run |" in text
    line = next(l for l in text.splitlines() if l.startswith("- **7.3.1:"))
    assert line.endswith("— holds where measured (4 comparison(s) not run).")
    assert "running, COP err: spacetime not run" in text
    assert "**quick run**" in text and "heavy_object.json missing" in text
    # a method that lost everywhere: the claim does not hold, in plain words
    put(tmp_path, "leave_subject_out", fake_eval("leave-subject-out", {"ddid": both(1.0, 9.0), "ko-badler": both(0.9, 7.0)}))
    text = RA.write_report(tmp_path / "R.md", tmp_path, {}, meta()).read_text()
    assert "**does not hold (4 of 4 measured comparisons fail)**" in next(l for l in text.splitlines() if l.startswith("- **7.3.1:"))


def test_heavy_claim_fails_when_the_response_is_wrong():
    c = C.claims_heavy_object(fake_heavy(-0.02, 0.05, 0.3))
    assert c[0].status.startswith("does not hold (2 of 2")
    assert "same sign: no" in c[0].checks[0][1]
    assert C.claims_heavy_object(None)[0].status == "not run"


def test_summary_markdown_states_claim_and_failure():
    spec = eval_leave_trial_out.SPEC
    res = fake_eval("leave-trial-out", {"ddid": both(0.95, 2.0), "ko-badler": both(0.9, 7.0)})
    text = C.summary_markdown(spec, res, "python x", "abc", 12.0, ["spacetime"], [])
    assert "## The paper's claim" in text and "## Does the claim hold?" in text
    assert "- spacetime not run: it is not in `METHODS` yet" in text
    assert "walking, GRF err: ddid 0.95 ≥ ko-badler 0.9 N/kg" in text and "**does not hold" in text
    assert "walking, COP err: ddid 2 < ko-badler 7 cm" in text


# ------------------------------------------------------------------------------------------------
# run_all orchestration (stand-in subprocesses)
# ------------------------------------------------------------------------------------------------
def _fake_argv(tmp_path: Path, fail: str):
    """script_argv stand-in: copy a fabricated JSON to where the script writes it, or fail."""
    src = {}
    for name, proto in (("leave_subject_out", "leave-subject-out"), ("leave_trial_out", "leave-trial-out"),
                        ("leave_category_out", "leave-category-out")):
        src[name] = tmp_path / f"src_{name}.json"
        src[name].write_text(json.dumps(fake_eval(proto, {"ddid": both(0.3, 2.0), "ko-badler": both(0.9, 7.0)})))
    src["heavy_object"] = tmp_path / "src_heavy.json"
    src["heavy_object"].write_text(json.dumps(fake_heavy(0.06, -0.04, 0.3)))
    src["sensitivity"] = tmp_path / "src_sensitivity.json"
    src["sensitivity"].write_text(json.dumps({"command": "python experiments/eval_sensitivity.py", "variants": {},
                                              "methods": {}, "complete": True}))
    for name in RA.APPLICATIONS:  # a made-up run of each: one result and one failure
        src[name] = tmp_path / f"src_{name}.json"
        src[name].write_text(json.dumps({"command": f"python experiments/{name}.py", "results": [
            {"trial": "a/b/c", "edit_name": "mu0.2", "output": {}}, {"trial": "a/b/d", "edit_name": "moon", "error": "InputError: x"}]}))

    def argv(s, o, trials):
        if s.name == fail:
            return [sys.executable, "-c", "import sys; print('solving...'); print('Traceback: boom in the solver'); sys.exit(3)"]
        dst = s.json_path(o.results, o.labels)
        code = (f"import os, shutil; os.makedirs({str(dst.parent)!r}, exist_ok=True); "
                f"shutil.copy({str(src[s.name])!r}, {str(dst)!r}); print('ok')")
        return [sys.executable, "-c", code]

    return argv


def test_failed_script_is_reported_and_the_others_run(tmp_path, monkeypatch, capsys):
    db = tmp_path / "db.h5"
    db.write_bytes(b"")
    res = tmp_path / "res"
    monkeypatch.setattr(RA, "script_argv", _fake_argv(tmp_path, fail="leave_trial_out"))
    rc = RA.main(["--db", str(db), "--results-dir", str(res)])
    assert rc == 1
    text = (res / "REPORT.md").read_text()
    assert "**failed: leave_trial_out**" in text
    assert "### leave_trial_out: exit status 3" in text and "Traceback: boom in the solver" in text
    assert "| leave_trial_out | failed |" in text
    for name in ("leave_subject_out", "leave_category_out", "heavy_object", "sensitivity", "editing", "filtering", "control"):
        assert f"| {name} | ok |" in text
        assert RA.BY_NAME[name].json_path(res).is_file()
    assert "[editing.json](editing.json); 2 run(s), 1 failed: a/b/d moon: InputError: x" in text
    assert "\nTraceback: boom in the solver\n" in (res / "logs" / "leave_trial_out.log").read_text()
    state = json.loads((res / "logs" / "run_all_state.json").read_text())
    assert state["scripts"]["leave_trial_out"]["status"] == "failed" and state["scripts"]["heavy_object"]["status"] == "ok"

    # --resume: the finished scripts are not rerun, the failed one is (and now succeeds)
    monkeypatch.setattr(RA, "script_argv", _fake_argv(tmp_path, fail="none"))
    rc = RA.main(["--db", str(db), "--results-dir", str(res), "--resume"])
    assert rc == 0
    out = capsys.readouterr().out
    assert out.count("not rerun (--resume)") == 7 and "== leave_trial_out: ok" in out
    text = (res / "REPORT.md").read_text()
    assert "| leave_subject_out | resumed |" in text and "| leave_trial_out | ok |" in text and "Failures" not in text


def test_script_that_exits_0_without_json_fails(tmp_path, monkeypatch):
    db = tmp_path / "db.h5"
    db.write_bytes(b"")
    monkeypatch.setattr(RA, "script_argv", lambda s, o, t: [sys.executable, "-c", "print('nothing written')"])
    rc = RA.main(["--db", str(db), "--results-dir", str(tmp_path / "r"), "--only", "heavy_object"])
    assert rc == 1
    text = (tmp_path / "r" / "REPORT.md").read_text()
    assert "exited 0 but" in text and "| leave_subject_out | skipped |" in text


def test_run_process_timeout_stops_the_child(tmp_path):
    r = RA.run_process("slow", [sys.executable, "-c", "import time; print('start', flush=True); time.sleep(60)"],
                       tmp_path / "slow.log", timeout_s=1.0, echo=False)
    assert r.status == "failed" and "time-out" in r.note and "start" in r.tail and r.wall_s < 30


def test_run_all_argument_errors(tmp_path, capsys):
    def err(argv):
        rc = RA.main(argv)
        e = capsys.readouterr().err.strip()
        assert rc == 2 and e.startswith("error:") and len(e.splitlines()) == 1, e
        return e

    assert "experiments/results" in err(["--quick", "--results-dir", str(C.RESULTS)])
    assert "known: leave_subject_out" in err(["--only", "leave_nothing_out"])
    assert "--data" in err(["--db", str(tmp_path / "none.h5"), "--results-dir", str(tmp_path)])
    assert "nope" in err(["--methods", "ddid,nope", "--results-dir", str(tmp_path)])
    assert RA.script_names("eval_leave_trial_out.py,heavy_object") == ["leave_trial_out", "heavy_object"]
    # --quick never defaults into experiments/results
    assert RA.parse_options(["--quick"]).results.resolve() != C.RESULTS.resolve()


# ------------------------------------------------------------------------------------------------
# Methods, reuse rules
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _M:
    needs_prior: bool


REG = {"ddid": _M(True), "ko-badler": _M(False)}


def test_resolve_methods_drops_unregistered_defaults(capsys):
    names, dropped = C.resolve_methods(None, ("ddid", "ko-badler", "spacetime"), REG)
    assert names == ["ddid", "ko-badler"] and dropped == ["spacetime"]
    assert "spacetime not run" in capsys.readouterr().err
    with pytest.raises(C.UsageError, match="unknown method.*spacetime"):
        C.resolve_methods("ddid,spacetime", (), REG)
    with pytest.raises(C.UsageError, match="empty"):
        C.resolve_methods(" , ", (), REG)


def test_training_sets_match_only_for_single_trial_subjects():
    meta_ = {"A/s1/w1": ("A/s1", "walk"), "A/s2/r1": ("A/s2", "run"), "A/s2/r2": ("A/s2", "run")}
    lto = C.training_sets(meta_, "leave-trial-out", list(meta_))
    lso = C.training_sets(meta_, "leave-subject-out", list(meta_))
    lco = C.training_sets(meta_, "leave-category-out", list(meta_))
    assert lto["A/s1/w1"] == lso["A/s1/w1"] == {"A/s2/r1", "A/s2/r2"}
    assert lto["A/s2/r1"] == {"A/s1/w1", "A/s2/r2"} != lso["A/s2/r1"]
    assert lco["A/s2/r1"] == {"A/s1/w1"}


def test_reuse_rules(tmp_path):
    db = tmp_path / "db.h5"
    db.write_bytes(b"x")
    meta_ = {"A/s1/w1": ("A/s1", "walk"), "A/s2/r1": ("A/s2", "run"), "A/s2/r2": ("A/s2", "run"), "A/s3/w2": ("A/s3", "walk")}
    trials = list(meta_)
    rec = {"category": "walk", "grf_err_n_per_kg": 0.5}
    doc = {"protocol": "leave-subject-out", "labels": "ground-truth", "reference_torques": "same-model", "db": str(db),
           "test_db": None, "db_stat": C.db_stat(db), "methods": {m: {"per_trial": {t: rec for t in trials}} for m in REG}}
    got, notes = C.reusable_records(doc, "leave-trial-out", ["ddid", "ko-badler"], trials, db, "ground-truth", REG, meta_)
    assert set(got["ko-badler"]) == set(trials)  # no prior: every trial
    assert set(got["ddid"]) == {"A/s1/w1", "A/s3/w2"}  # same training trials under both protocols only there
    # leave-category-out: a run's prior is {w1, w2} under both; a walk's is not (w2 / w1 is left out)
    got, _ = C.reusable_records(doc, "leave-category-out", ["ddid"], trials, db, "ground-truth", REG, meta_)
    assert set(got["ddid"]) == {"A/s2/r1", "A/s2/r2"}
    for bad, why in (({"labels": "kinematic"}, "labels"), ({"reference_torques": "fitted"}, "torque reference"),
                     ({"db": str(tmp_path / "other.h5")}, "evaluated"),
                     ({"db_stat": {"size": 0, "mtime_ns": 0}}, "changed"), ({"git_commit": "f" * 40}, "commit")):
        got, notes = C.reusable_records({**doc, **bad}, "leave-trial-out", ["ko-badler"], trials, db, "ground-truth", REG, meta_)
        if why == "commit" and "unknown" in C.git_commit():
            continue
        assert got == {} and why in notes[0], (bad, notes)
    # missing trials of a prior-free method are solved, and said so
    part = {**doc, "methods": {"ko-badler": {"per_trial": {"A/s1/w1": rec}}}}
    got, notes = C.reusable_records(part, "leave-trial-out", ["ko-badler"], trials, db, "ground-truth", REG, meta_)
    assert list(got["ko-badler"]) == ["A/s1/w1"] and "3 of the 4" in notes[0]


# ------------------------------------------------------------------------------------------------
# One evaluation script on a real one-trial database (no solve: every record is reused)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def walk_db(tmp_path_factory):
    if not (DATA / "OpenSimGait2354_Walk").is_dir():
        pytest.skip(f"../shared/data not found at {DATA} (needed to import a real trial)")
    from ddid_jax.io.database import write_database
    from ddid_jax.io.importer import discover_trials, import_trials

    found, _ = discover_trials(DATA)
    subjects, records, failed = import_trials([t for t in found if t.name == TRIAL])
    assert not failed and len(records) == 1
    db = tmp_path_factory.mktemp("exp") / "walk.h5"
    write_database(db, subjects, records)
    return db


def test_eval_script_argument_errors(walk_db, tmp_path, capsys):
    def err(argv):
        rc = eval_leave_trial_out.main(argv)
        e = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and e[-1].startswith("error:"), e
        return e[-1]

    assert "nope" in err(["--db", str(walk_db), "--methods", "ko-badler,nope", "--out", str(tmp_path / "o")])
    assert "no database" in err(["--db", str(tmp_path / "none.h5"), "--methods", "ko-badler"])
    assert "A/b/none" in err(["--db", str(walk_db), "--methods", "ko-badler", "--trials", "A/b/none", "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()  # nothing written on a bad command line
    with pytest.raises(SystemExit):
        eval_leave_trial_out.main(["--db", str(walk_db), "--labels", "plates"])


def test_eval_script_reuses_records(walk_db, tmp_path, capsys):
    lso = fake_eval("leave-subject-out", {
        "ddid": {"walk": {"grf_err_n_per_kg": 0.3, "cop_err_cm": 2.0, "tau_hka_rmse_n_m_per_kg": 0.1}},
        "ko-badler": {"walk": {"grf_err_n_per_kg": 0.9, "cop_err_cm": 7.0, "tau_hka_rmse_n_m_per_kg": 0.5}}}, db=str(walk_db))
    for d in lso["methods"].values():
        d["per_trial"] = {TRIAL: dict(next(iter(d["per_trial"].values())))}
    lso["db_stat"] = C.db_stat(walk_db)
    src = tmp_path / "lso.json"
    src.write_text(json.dumps(lso))
    out = tmp_path / "lto"
    rc = eval_leave_trial_out.main(["--db", str(walk_db), "--methods", "ddid,ko-badler", "--trials", TRIAL,
                                    "--out", str(out), "--reuse-json", str(src)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "solving nothing" in printed and "claim 7.2.2: holds" in printed
    res = json.loads((out / "evaluation.json").read_text())
    assert res["protocol"] == "leave-trial-out" and res["trials"] == [TRIAL] and res["complete"] is True
    assert res["methods"]["ko-badler"]["per_trial"][TRIAL]["grf_err_n_per_kg"] == 0.9
    assert res["methods"]["ddid"]["overall"]["grf_err_n_per_kg"] == 0.3
    assert res["methods"]["ddid"]["reused_trials"] == [TRIAL]
    summary = (out / "summary.md").read_text()
    assert "it needs no prior, so its answer is the same under every protocol" in summary
    assert "learns from exactly the same database trials" in summary
    assert "walking, GRF err: ddid 0.3 < ko-badler 0.9 N/kg" in summary and "spacetime not run" in summary
    assert "Reused records:" in (out / "report.md").read_text()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
