"""``sampo reproduce table5``: every row trained and scored on the same inputs, the table in the
paper's layout with mean ± std, the row-by-row comparison with the paper's direction, and a
rerun that finds every run done."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from sampo.apps.table5 import ROWS, Table5Config, build_table, render_table
from sampo.cli import main
from tests.test_quickstart import TINY_PRESET, TINY_PROTOCOL


def _reproduce_args(tmp_path: Path, rows: str) -> tuple[Path, list[str]]:
    """The table's folder and a one-seed ``sampo reproduce table5`` of ``rows`` on the tiny preset
    and protocol (written in ``tmp_path``)."""
    preset, protocol = tmp_path / "tiny.yaml", tmp_path / "tiny-protocol.yaml"
    preset.write_text(yaml.safe_dump(TINY_PRESET))
    protocol.write_text(yaml.safe_dump(TINY_PROTOCOL))
    out = tmp_path / "t5"
    args = ["reproduce", "table5", "--out", str(out), "--preset", str(preset), "--protocol",
            str(protocol), "--rows", rows, "--seeds", "1", "--workers", "1",
            "--budget-minutes", "1", "--quiet", "num_videos=2"]  # fmt: skip
    return out, args


def _result(row, seed, cf, noop):
    metrics = {"cf_acc": cf, "noop_res": noop, "aa_cos": 0.5, "fvd": None}
    return {"row": row, "seed": seed, "steps": 10, "metrics": metrics}


def test_table_reports_mean_std_and_whether_each_step_moved_as_in_the_paper():
    base, planner = "continuous_renderer", "temporal_planner"
    results = [_result(base, 0, 70.0, 10.0), _result(base, 1, 72.0, 10.0),
               _result(planner, 0, 80.0, 12.0), _result(planner, 1, 82.0, 10.0)]  # fmt: skip
    cfg = Table5Config(rows=["continuous_renderer", "temporal_planner"], budget_minutes=3)
    table = build_table(results, cfg)
    cf = table["rows"][1]["metrics"]["cf_acc"]
    assert cf["mean"] == 81.0 and abs(cf["std"] - 2**0.5) < 1e-9  # sample std over the seeds
    d = {x["metric"]: x for x in table["directions"]}
    assert d["cf_acc"]["same_direction"] and not d["cf_acc"]["within_noise"]  # paper: 71 -> 75
    assert not d["noop_res"]["same_direction"]  # paper: 20 -> 17, ours went up
    assert "fvd" not in d  # no number, no verdict
    md = render_table(table)
    assert "| + temporal planner | multi | passive cond." in md and "81.0 ± 1.4" in md
    assert "CF Acc (%): +10 (paper +4): as in the paper" in md


def test_reproduce_table5_runs_each_row_on_shared_inputs_and_resumes(tmp_path, capsys):
    out, args = _reproduce_args(tmp_path, "continuous_renderer,acvf")
    assert main(args) == 0
    table = json.loads((out / "table5.json").read_text())
    assert [r["row"] for r in table["rows"]] == ["continuous_renderer", "acvf"]
    assert all(r["seeds"] == 1 and r["steps"] == [3] for r in table["rows"])
    # each row really is its configuration of the world model
    for key, mode, planner in (
        ("continuous_renderer", "adaln", "single"),
        ("acvf", "acvf", "multi"),
    ):
        cfg = yaml.safe_load((out / "runs" / key / "seed0" / "world" / "config.yaml").read_text())
        assert cfg["model"]["action_mode"] == mode and cfg["model"]["planner"] == planner
        assert cfg["rollout"]["enabled"] is False  # both rows are teacher-forced
    assert (out / "shared" / "data" / "meta.json").exists()  # one data set for every row
    assert "| Continuous renderer |" in (out / "table5.md").read_text()
    capsys.readouterr()
    assert main(args) == 0  # a rerun finds both runs done
    assert "runs of" not in capsys.readouterr().out
    assert set(ROWS) >= {"continuous_renderer", "sampo_pp"}


def test_sampo_row_comes_first_on_its_own_vq_tokenizer_with_the_same_budgets(tmp_path, capsys):
    out, args = _reproduce_args(tmp_path, "sampo,continuous_renderer")
    assert main(args) == 0
    table = json.loads((out / "table5.json").read_text())
    sampo, base = table["rows"]
    assert sampo["row"] == "sampo" and base["row"] == "continuous_renderer"
    assert sampo["steps"] == base["steps"] == [3]  # the same world-model budget
    # its own VQ tokenizer, trained once with the continuous tokenizer's budget
    shared = out / "shared"
    vq_cfg = yaml.safe_load((shared / "vq_tokenizer" / "config.yaml").read_text())["tokenizer"]
    cont_cfg = yaml.safe_load((shared / "tokenizer" / "config.yaml").read_text())["tokenizer"]
    assert vq_cfg["model"]["kind"] == "vq" and "kind" not in cont_cfg["model"]
    for key in ("steps", "batch_size", "time_budget_minutes"):
        assert vq_cfg["train"][key] == cont_cfg["train"][key]
    assert table["tokenizers"]["vq"]["steps"] == table["tokenizers"]["continuous"]["steps"] == 6
    world = yaml.safe_load((out / "runs" / "sampo" / "seed0" / "world" / "config.yaml").read_text())
    assert world["model"]["family"] == "sampo"
    result = json.loads((out / "runs" / "sampo" / "seed0" / "result.json").read_text())
    assert result["tokenizer"] == str((shared / "vq_tokenizer").resolve())
    # same metric definitions; No-op Res. has no control residual to measure: null, with why
    m = sampo["metrics"]
    assert 0 <= m["cf_acc"]["mean"] <= 100 and m["drift_100"]["mean"] > 0
    assert m["noop_res"]["mean"] is None and "no velocity field" in sampo["notes"]["noop_res"]
    assert "velocity" not in base["notes"].get("noop_res", "")  # its own reason, if any
    assert "I3D" in base["notes"]["fvd"]  # every row's null cells keep their reason
    assert all(d["row"] != "continuous_renderer" for d in table["directions"])  # not vs SAMPO
    md = (out / "table5.md").read_text()
    body = [line for line in md.splitlines() if line.startswith("| ")]
    assert body[1].startswith("| SAMPO (conference) | single | affine (adaLN) | legacy |")
    assert body[2].startswith("| Continuous renderer |")
    assert "- SAMPO (conference), No-op Res (%): discrete next-scale prediction" in md
    assert "- vq tokenizer: 6 steps in" in md
    capsys.readouterr()
    assert main(args) == 0  # a rerun finds both runs done and trains no tokenizer
    again = capsys.readouterr().out
    assert "runs of" not in again and "VQ tokenizer" not in again
    assert main([*args, "--no-sampo"]) == 0  # the flag leaves the row out
    assert [r["row"] for r in json.loads((out / "table5.json").read_text())["rows"]] == [
        "continuous_renderer"
    ]


def test_sampo_flag_selects_the_row_and_refuses_an_empty_selection(tmp_path, capsys):
    assert Table5Config().selected()[0] == "sampo" and "sampo" in ROWS  # first, on by default
    assert "sampo" not in Table5Config(sampo=False).selected()
    out = tmp_path / "t5"
    assert main(["reproduce", "table5", "--out", str(out), "--rows", "sampo", "--no-sampo"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "nothing to run" in err and not out.exists()
