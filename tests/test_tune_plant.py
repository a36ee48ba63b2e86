"""`scorpio tune --plant FILE` and `scorpio paper --plant FILE`: tuning and judging on an
identified robot's plant (issue 25, item 7), on the real FMU.

One PID study of 30 evaluations on a plant file written here (``M`` +10 %, ``L`` -10 %,
``J_p`` +10 %; one seed) is shared by the tests of this module; a one-
evaluation study of the default plant gives the same first trial (the documented start
point) on the nominal plant to compare with. The study and the paper run on two workers
(CI's two cores: the results do not depend on it). The paper report on that plant runs one seed
without the condition maps, with the PID's parameters from the study above.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from proc_tools import assert_one_line_exit_2, command_in_process, scorpio_cli

from scorpio.fmu.variables import default_parameters
from scorpio.pipeline.sim.plant_file import plant_hash

BUDGET = 30
CHANGED = {"M": 1.10, "L": 0.90, "J_p": 1.10}


def write_plant(path: Path, factors: dict[str, float], comment: str = "") -> dict:
    """A plant file as `scorpio identify` writes one: ``[plant]`` and an information table."""
    d = default_parameters()
    values = {k: round(float(d[k]) * f, 6) for k, f in factors.items()}
    path.write_text("# a robot identified from its log" + comment + "\n[plant]\n"
                    + "".join(f"{k} = {v!r}\n" for k, v in values.items())
                    + '\n[identified]\nlog = "robot.mcap"\n')
    return values


@pytest.fixture(scope="module")
def studies(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("tune_plant")
    write_plant(d / "robot.toml", CHANGED)
    p = scorpio_cli("tune", "pid", "--plant", str(d / "robot.toml"), "--budget", str(BUDGET),
                    "--seed", "0", "--seeds", "1", "--workers", "2", "--keep-runs",
                    "--out", str(d / "robot"), timeout=900)
    assert p.returncode == 0, p.stderr
    (d / "robot.stdout").write_text(p.stdout)
    (d / "robot.stderr").write_text(p.stderr)
    p = scorpio_cli("tune", "pid", "--budget", "1", "--seed", "0", "--seeds", "1",
                    "--workers", "1", "--out", str(d / "nominal"), timeout=600)
    assert p.returncode == 0, p.stderr
    return {"dir": d, "plant": d / "robot.toml", "robot": d / "robot",
            "nominal": d / "nominal"}


def test_study_json_records_the_plant_file(studies):
    values = {k: round(float(default_parameters()[k]) * f, 6) for k, f in CHANGED.items()}
    info = json.loads((studies["robot"] / "study.json").read_text())
    rec = info["plant"]
    assert rec["path"] == str(studies["plant"])
    assert rec["values"] == values
    assert rec["sha256"] == plant_hash(values) and len(rec["sha256"]) == 64
    assert set(rec["differs"]) == set(CHANGED)
    assert rec["differs"]["M"] == [default_parameters()["M"], values["M"]]
    # written before the first evaluation, for --resume; the same record
    assert json.loads((studies["robot"] / "plant.json").read_text()) == rec
    assert f"--plant {studies['plant']}" in info["command"]
    assert info["n_trials"] == BUDGET
    # the same convergence report as the committed studies: every criterion, the
    # hypervolume history, the box history, front.png
    c = info["convergence"]
    assert set(c["criteria"]) == {"hypervolume", "refinement", "neighbours", "box_edges",
                                  "seeds"}
    assert c["evaluations"] == BUDGET and c["hypervolume_history"] and c["boxes"]
    assert (studies["robot"] / "front.png").read_bytes()[:4] == b"\x89PNG"
    # a nominal study records no plant (its files keep the bytes they had)
    nominal = json.loads((studies["nominal"] / "study.json").read_text())
    assert "plant" not in nominal and not (studies["nominal"] / "plant.json").exists()
    # the CLI says which plant, on stderr as it starts and in the summary
    assert "M 175 -> 192.5" in (studies["dir"] / "robot.stderr").read_text()
    assert f"plant: {studies['plant']}" in (studies["dir"] / "robot.stdout").read_text()


def test_every_evaluation_ran_on_the_plant_file(studies):
    values = json.loads((studies["robot"] / "plant.json").read_text())["values"]
    runs = sorted((studies["robot"] / "batches").glob("b*/runs/*/run.json"))
    assert len(runs) == 4 * BUDGET  # four scenarios per evaluation, every one kept
    for f in runs[::17]:
        plant = json.loads(f.read_text())["scenario"]["plant"]
        assert {k: plant[k] for k in values} == values, f
    # cog_change's payload steps still act on that plant (a scenario's own settings)
    # (both 5 kg weights in every cog_change run that balanced to its end, 40 s)
    held = 0
    for f in (f for f in runs if "cog_change" in f.parent.name):
        ts = pd.read_parquet(f.parent / "timeseries.parquet", columns=["t", "payload_mass"])
        if ts["t"].iloc[-1] > 39.0:
            held += 1
            assert ts["payload_mass"].max() == 10.0, f
    assert held >= 1
    # the first trial is the documented start point in both studies: the same gains,
    # other objectives on the other plant
    a = pd.read_parquet(studies["robot"] / "trials.parquet").set_index("number").loc[0]
    b = pd.read_parquet(studies["nominal"] / "trials.parquet").set_index("number").loc[0]
    keys = [k for k in a.index if k.startswith("p.")]
    assert (a[keys] == b[keys]).all()
    assert a["rejection"] != b["rejection"] and a["effort"] != b["effort"]


def test_resume_on_another_plant_is_refused(studies, capsys, tmp_path):
    robot, plant = studies["robot"], studies["plant"]
    before = {f: (robot / f).read_bytes() for f in ("trials.parquet", "study.json")}
    other = tmp_path / "other.toml"
    write_plant(other, {"M": 1.2})
    args = ["pid", "--budget", str(BUDGET), "--seed", "0", "--seeds", "1", "--out"]
    code, err = command_in_process(capsys, "tune", *args, str(robot), "--resume",
                                   "--plant", str(other))
    assert_one_line_exit_2(code, err, str(plant), str(other), "another plant")
    code, err = command_in_process(capsys, "tune", *args, str(robot), "--resume")
    assert_one_line_exit_2(code, err, str(plant), "none")
    code, err = command_in_process(capsys, "tune", "pid", "--budget", "1", "--seed", "0",
                                   "--seeds", "1", "--out", str(studies["nominal"]),
                                   "--resume", "--plant", str(plant))
    assert_one_line_exit_2(code, err, "default plant", str(plant))
    assert {f: (robot / f).read_bytes() for f in before} == before
    # the same values under another path and with other comments are the same plant:
    # the finished study is read back, evaluation for evaluation, and keeps the record
    # (path) it was started with
    same = tmp_path / "copy.toml"
    write_plant(same, CHANGED, comment=" (copied)")
    code, err = command_in_process(capsys, "tune", *args, str(robot), "--resume",
                                   "--plant", str(same), "--workers", "1")
    assert code == 0, err
    assert {f: (robot / f).read_bytes() for f in before} == before


BAD = {
    "no_table.toml": ("M = 180.0\n", "no [plant] table"),
    "unknown.toml": ("[plant]\nmass = 180.0\n", "plant.mass"),
    "unphysical.toml": ("[plant]\nM = -5.0\n", "plant.M"),
    "wrong_type.toml": ('[plant]\nL = "tall"\n', "plant.L"),
    "not_toml.toml": ("[plant\nM = 1\n", "not_toml.toml"),
    "run_key.toml": ("[plant]\nseed = 3\n", "plant.seed"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_a_bad_plant_file_is_one_line_and_writes_nothing(name, tmp_path, capsys):
    text, said = BAD[name]
    f = tmp_path / name
    f.write_text(text)
    out = tmp_path / "study"
    code, err = command_in_process(capsys, "tune", "pid", "--budget", "5", "--plant",
                                   str(f), "--out", str(out))
    assert_one_line_exit_2(code, err, said)
    assert not out.exists()


def test_a_missing_plant_file_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "study"
    code, err = command_in_process(capsys, "tune", "anc", "--budget", "5", "--plant",
                                   str(tmp_path / "id" / "identified.toml"), "--out", str(out))
    assert_one_line_exit_2(code, err, "identified.toml", "not found")
    assert not out.exists()
    # the library refuses it the same way, before the directory is made
    from scorpio.errors import ConfigError
    from scorpio.pipeline.tuning.study import run_study

    with pytest.raises(ConfigError, match="plant file not found"):
        run_study("pid", 5, 0, out, plant=tmp_path / "nope.toml", seeds=1)
    assert not out.exists()


# --- scorpio paper --plant --------------------------------------------------------------

def test_condition_maps_scale_the_plant_files_values(studies):
    from scorpio.pipeline.analysis.claims import load_claims
    from scorpio.pipeline.analysis.paper import conditions_batch

    values = json.loads((studies["robot"] / "plant.json").read_text())["values"]
    spec, table, _ = conditions_batch(load_claims(), 4, seeds=1, plant=studies["plant"])
    nominal, _, _ = conditions_batch(load_claims(), 4, seeds=1)
    assert [r.label for r in spec.runs] == [r.label for r in nominal.runs]
    assert spec.spec_hash() != nominal.spec_hash()
    for r in spec.runs[:: max(1, len(spec.runs) // 7)]:
        j = int(r.label.rsplit("/c", 1)[1])
        # the model-error conditions scale this robot's values, not the FMU defaults
        assert r.overrides["plant.M"] == pytest.approx(values["M"] * table["mass_error"][j])
        assert r.overrides["plant.J_p"] == pytest.approx(
            values["J_p"] * table["inertia_error"][j])
        assert r.overrides["plant.L"] == pytest.approx(values["L"] * table["cog_height_error"][j])
        # a value condition still sets its key (the current limit)
        assert r.overrides["plant.I_max"] == table["current_limit"][j]


@pytest.fixture(scope="module")
def paper_dir(studies) -> Path:
    out = studies["dir"] / "paper"
    p = scorpio_cli("paper", "--seeds", "1", "--conditions", "0", "--workers", "2",
                    "--plant", str(studies["plant"]), "--params", f"pid={studies['robot']}",
                    "--out", str(out), "--json", timeout=900)
    assert p.returncode == 0, p.stderr
    (out.parent / "paper.json").write_text(p.stdout)
    return out


def test_paper_on_the_plant_file_says_which_plant_and_parameters(studies, paper_dir):
    rec = json.loads((studies["robot"] / "plant.json").read_text())
    summary = json.loads((paper_dir.parent / "paper.json").read_text())
    assert summary["plant"]["sha256"] == rec["sha256"]
    assert summary["params"]["pid"]["study"] == str(studies["robot"])
    md = (paper_dir / "claims.md").read_text()
    assert "**Plant and parameters**" in md
    assert f"{studies['plant']} (sha256 {rec['sha256'][:12]}" in md
    assert "M 175 -> 192.5" in md and "J_p" in md
    # the ANC keeps its shipped file, tuned on the default plant, and the report says so
    assert "anc: the shipped data/controllers/anc.toml, tuned on the FMU's default plant" \
        " (data/tuning/) — not on this plant" in md
    assert f"pid: {studies['robot'] / 'selected.toml'} (from the study {studies['robot']}, " \
        f"tuned on {studies['plant']}" in md
    assert "Plant and parameters" in (paper_dir / "index.html").read_text()
    # every run of the batch on the plant file, the PID with the study's pick
    batch = json.loads((paper_dir / "batch" / "batch.json").read_text())
    assert batch["spec"]["plant_values"] == {f"plant.{k}": v for k, v in rec["values"].items()}
    picked = json.loads((studies["robot"] / "study.json").read_text())["picked"]["overrides"]
    # (C5's carried-over run, a second batch, on it too)
    runs = sorted((paper_dir / "batch" / "runs").glob("*/run.json")) \
        + sorted((paper_dir / "carried" / "runs").glob("*/run.json"))
    assert len(runs) == summary["runs"]
    for f in runs:
        meta = json.loads(f.read_text())
        assert {k: meta["scenario"]["plant"][k] for k in rec["values"]} == rec["values"], f
    pid = [json.loads(f.read_text()) for f in runs if "-pid-" in f.parent.name]
    assert pid and all(m["controller"]["params"]["speed"]["i_limit"]
                       == picked["speed.i_limit"] for m in pid)
    # the PID study (30 evaluations) has not converged: the claims resting on it are
    # undecided, never holds or fails
    claims = json.loads((paper_dir / "claims.json").read_text())
    on_pid = [c for c in claims if any("pid" == s for s in c.get("studies", {}))]
    assert on_pid and all(not c["decided"] for c in on_pid)
    # the front readings read only studies of this plant: the PID's study is one, the
    # ANC's committed study (the default plant) is not
    fronts = [c["front_reading"] for c in claims if c.get("front_reading")]
    assert fronts and all(f["text"].startswith("no front reading: anc ")
                          and "no tune study on this report's plant" in f["text"]
                          for f in fronts if "anc" in (f["a"], f["b"]))


def test_paper_resume_on_another_plant_is_refused(studies, paper_dir, tmp_path):
    from scorpio.errors import ConfigError
    from scorpio.pipeline.analysis.paper import run_paper

    other = tmp_path / "other.toml"
    write_plant(other, {"L": 1.2})
    before = (paper_dir / "batch" / "batch.json").read_bytes()
    with pytest.raises(ConfigError, match="another plant") as exc:
        run_paper(paper_dir, seeds=1, conditions=0, workers=1, resume=True, plant=other,
                  params={"pid": studies["robot"]})
    assert str(studies["plant"]) in str(exc.value) and str(other) in str(exc.value)
    with pytest.raises(ConfigError, match="another plant"):
        run_paper(paper_dir, seeds=1, conditions=0, workers=1, resume=True,
                  params={"pid": studies["robot"]})
    assert (paper_dir / "batch" / "batch.json").read_bytes() == before


def test_paper_bad_plant_or_params_is_one_line_before_anything_is_made(tmp_path, capsys):
    out = tmp_path / "paper"
    code, err = command_in_process(capsys, "paper", "--seeds", "1", "--conditions", "0",
                                   "--plant", str(tmp_path / "nope.toml"), "--out", str(out))
    assert_one_line_exit_2(code, err, "nope.toml", "not found")
    code, err = command_in_process(capsys, "paper", "--seeds", "1", "--conditions", "0",
                                   "--params", "mpc=x.toml", "--out", str(out))
    assert_one_line_exit_2(code, err, "mpc")
    code, err = command_in_process(capsys, "paper", "--seeds", "1", "--conditions", "0",
                                   "--params", "pid", "--out", str(out))
    assert_one_line_exit_2(code, err, "NAME=PATH")
    bad = tmp_path / "bad.toml"
    shutil.copy(Path(__file__).parents[1] / "data" / "controllers" / "pid.toml", bad)
    bad.write_text(bad.read_text() + "\n[nonsense]\nx = 1\n")
    code, err = command_in_process(capsys, "paper", "--seeds", "1", "--conditions", "0",
                                   "--params", f"pid={bad}", "--out", str(out))
    assert_one_line_exit_2(code, err, "bad.toml")
    assert not out.exists()
