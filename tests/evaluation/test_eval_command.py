"""``sampo eval`` end to end through the CLI on a tiny world: metrics.json, report.md, figures,
mean ± std over seeds, null metrics with their reasons, the sample reduction, and the errors
for bad input. One module-scoped evaluation (with I3D for FVD) serves most assertions; the other
runs skip I3D (``--no-perceptual`` or clips shorter than I3D's 9 frames)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import statistics

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from sampo.cli import main
from sampo.data.meta import DatasetMeta
from sampo.data.store import write_episode, write_meta
from sampo.evaluation.evaluate import EvalOptions, evaluate
from sampo.evaluation.report import DESCRIPTIONS, METRIC_KEYS
from tests.helpers.tiny_world import tiny_model, tiny_tokenizer, write_square_store

torch.set_num_threads(1)

# pusht-fast, cut down: 4 clips of 2 + 7 frames (I3D's minimum of 9), 2 samples each
FAST = ["num_videos=4", "horizon=7", "drift_horizon=8", "cf_clips=8"]


def _awake_checkpoint(root, *overrides: str):
    """A tiny model as after some training: the zero-initialised layers (drift head, adaptive
    norms) get small random weights and the ACVF control path is open (eta_s = 0 at
    initialisation, where the model ignores the action)."""
    model = tiny_model(*overrides)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("acvf.eta"):
                p.fill_(1.0)
            elif p.abs().max() == 0:
                p.copy_(0.05 * torch.randn(p.shape, generator=g))
            if name.endswith("acvf.basis"):
                p.mul_(30.0)
    model.save_pretrained(root, tokenizer=tiny_tokenizer())
    return root


def _run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["eval", *argv])
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_world")
    return {
        "root": root,
        # hold segments: exact zeros and a controller's jitter (near-null, not zero)
        "data": write_square_store(root / "data", noop_jitter=0.01),
        "ckpt": _awake_checkpoint(root / "ckpt"),
    }


@pytest.fixture(scope="module")
def report(world):
    """One evaluation with two seeds, every metric and every figure."""
    out = world["root"] / "report"
    rc, stdout, stderr = _run(
        str(world["ckpt"]), "--data", str(world["data"]), "--protocol", "pusht-fast",
        "--out", str(out), "--seeds", "0", "1", "--quiet", *FAST,
    )  # fmt: skip
    assert rc == 0, stderr
    return {"out": out, "stdout": stdout, "metrics": json.loads((out / "metrics.json").read_text())}


# ---------------------------------------------------------------------------------- report


def test_metrics_json_holds_every_metric_as_a_number(report):
    m = report["metrics"]
    for key in METRIC_KEYS:
        assert isinstance(m[key], float) and math.isfinite(m[key]), (key, m[key])
    assert -1.0 <= m["aa_cos"] <= 1.0 and 0.0 <= m["cf_acc"] <= 100.0
    assert m["noop_res"] >= 0 and m["drift_100"] > 0 and m["fvd"] >= 0
    assert m["psnr"] > 0 and 0 < m["lpips"] < 1 and -1 <= m["ssim"] <= 1
    # No-op Res. is read on the near-null steps whose action is not exactly a_∅: at ā = 0 the
    # control effect is 0 by construction, so a value of 0 there would measure nothing
    assert m["noop_res"] > 0 and len(m["noop_res_per_scale"]) == 4
    assert min(m["noop_res_per_scale"]) > 0
    c = m["counts"]
    assert 0 < c["noop_exact_zero_steps"] < c["noop_near_null_steps"]
    assert c["noop_steps"] == min(8, c["noop_near_null_steps"] - c["noop_exact_zero_steps"])
    share = c["noop_exact_zero_steps"] / c["noop_near_null_steps"]
    assert m["noop_exact_zero_share"] == pytest.approx(share)
    assert f"{c['noop_exact_zero_steps']} of {c['noop_near_null_steps']}" in m["notes"]["noop_res"]
    # cf_clips=8: a metric from this few pairs says so (careless import report I12)
    assert "pair(s) only" in m["notes"]["cf_acc"] and c["cf_pairs"] <= 8
    # the control path is open: actions change the velocity at every scale
    assert len(m["action_energy_per_scale"]) == 4 and min(m["action_energy_per_scale"]) > 0
    assert len(m["aa_cos_per_scale"]) == 4 and len(m["drift_curve"]) == 8
    assert m["protocol"]["name"] == "pusht-fast" and m["protocol"]["horizon"] == 7
    c = m["counts"]
    assert c["videos"] == 4 and c["drift_horizon"] == 8 and c["cf_points"] == 8
    assert c["fvd_real_videos"] == 4 and c["fvd_generated_videos"] == 4  # 1 sample per clip
    assert all(isinstance(v, str) for v in m["notes"].values())
    assert {"cf_acc", "noop_res", "drift_100", "latent_distance"} <= set(m["definitions"])
    assert m["model"]["action_mode"] == "acvf" and m["timing"]["total"] > 0


def test_several_seeds_give_the_mean_and_the_sample_std(report):
    m = report["metrics"]
    assert m["seeds"] == [0, 1] and len(m["per_seed"]) == 2
    for key in METRIC_KEYS:
        vals = [s[key] for s in m["per_seed"]]
        assert m[key] == pytest.approx(statistics.mean(vals), rel=1e-12)
        assert m["std"][key] == pytest.approx(statistics.stdev(vals), rel=1e-9, abs=1e-15)
    # the seeds change the sampling noise, so the sampled futures differ
    assert m["std"]["psnr"] > 0 and m["std"]["drift_100"] > 0
    assert len(m["std"]["action_energy_per_scale"]) == 4
    assert "±" in report["stdout"] and "report" in report["stdout"]


def test_report_md_has_the_table_with_std_figures_and_definitions(report):
    text = (report["out"] / "report.md").read_text()
    assert text.startswith("# sampo evaluation: pusht-fast")
    assert "seeds: 0, 1 (mean ± std over seeds)" in text
    for key in METRIC_KEYS:
        row = next(
            line for line in text.splitlines() if line.startswith(f"| {DESCRIPTIONS[key][0]} |")
        )
        assert "±" in row and "—" not in row, row
    assert "## Per scale (coarsest first)" in text and "| 8x8 |" in text
    for f in ("drift.png", "action_energy.png", "rollout_strip.png", "counterfactual.png"):
        assert f"]({f})" in text
    assert "rollout_grid." in text and "## Definitions" in text and "## Counts" in text


def test_figures_and_videos_are_written(report):
    out = report["out"]
    for f in ("drift.png", "action_energy.png", "counterfactual.png", "rollout_strip.png"):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f
    video = [p for p in out.glob("rollout_grid.*") if p.suffix in (".mp4", ".gif")]
    assert len(video) == 1 and video[0].stat().st_size > 0
    # the strip: per clip a ground-truth row above a prediction row, context + horizon columns
    strip = iio.imread(out / "rollout_strip.png")
    assert strip.shape[:2] == (4 * 2 * (64 + 2), 9 * (64 + 2))
    # Fig. 5: ground truth + three branches, one column per frame (labels around the image)
    fig = iio.imread(out / "counterfactual.png")
    assert fig.shape[0] > 4 * 64 and fig.shape[1] > 9 * 64
    curves = json.loads((out / "drift_curve.json").read_text())
    m = report["metrics"]
    assert curves["seeds"] == [0, 1] and curves["k"] == list(range(1, 9))
    assert [len(c) for c in curves["curves"]] == [8, 8]
    for seed, c in zip(m["per_seed"], curves["curves"]):
        assert seed["drift_100"] == pytest.approx(float(np.mean(c)), rel=1e-12)
    assert curves["mean"] == pytest.approx(np.mean(curves["curves"], axis=0).tolist())


# ---------------------------------------------------------------------------------- nulls


def test_metrics_that_cannot_be_computed_are_null_with_a_reason(world, tmp_path):
    ckpt = _awake_checkpoint(tmp_path / "free", "action_conditioned=false")
    out = tmp_path / "report"
    rc, stdout, stderr = _run(
        str(ckpt), "--data", str(world["data"]), "--protocol", "pusht-fast", "--out", str(out),
        "--no-perceptual", "--quiet", "cf_clips=4", "drift_horizon=4",
    )  # fmt: skip
    assert rc == 0, stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in ("psnr", "ssim", "lpips", "fvd"):
        assert m[key] is None and "--no-perceptual" in m["notes"][key]
    assert m["cf_acc"] is None and "action-free" in m["notes"]["cf_acc"]
    assert m["noop_res"] is None and "action-free" in m["notes"]["noop_res"]
    assert isinstance(m["aa_cos"], float) and isinstance(m["drift_100"], float)
    assert "action-free" in m["notes"]["aa_cos"]  # motion only: no action's effect (report I11)
    # v^s of an action-free model does not take an action: E_s = 0 by construction
    assert (
        m["action_energy_per_scale"] == [0.0] * 4 and "action-free" in m["notes"]["action_energy"]
    )
    assert m["std"] == {}  # one seed: no std
    text = (out / "report.md").read_text()
    assert "| CF Acc. | — (the model is action-free" in text and "## Notes" in text
    assert "null" in stdout and "action-free" in stdout
    assert (out / "drift.png").exists()
    assert not (out / "counterfactual.png").exists() and not (out / "rollout_strip.png").exists()
    # again into the same --out without figures: the earlier ones go, and the report says so
    rc, _, stderr = _run(
        str(ckpt), "--data", str(world["data"]), "--protocol", "pusht-fast", "--out", str(out),
        "--no-perceptual", "--no-figures", "--quiet", "cf_clips=4", "drift_horizon=4",
    )  # fmt: skip
    assert rc == 0, stderr
    assert not (out / "drift.png").exists()
    assert "drift.png" in json.loads((out / "metrics.json").read_text())["notes"]["figures"]


def test_short_clips_give_no_fvd_and_passive_models_a_noop_residual(world, tmp_path):
    ckpt = _awake_checkpoint(tmp_path / "concat", "action_mode=concat")
    out = tmp_path / "report"
    rc, _, stderr = _run(
        str(ckpt), "--data", str(world["data"]), "--protocol", "pusht-fast", "--out", str(out),
        "--no-figures", "--quiet", "num_videos=2", "horizon=3", "cf_clips=4", "drift_horizon=4",
    )  # fmt: skip
    assert rc == 0, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["fvd"] is None and ">= 9" in m["notes"]["fvd"]  # 2 + 3 frames per clip
    # the control effect is v(a) - v(a_∅) of the whole network: passive conditioning has one
    # too (the paper's Table V reports No-op Res. for its passive rows)
    assert isinstance(m["noop_res"], float) and m["noop_res"] > 0
    assert all(isinstance(m[k], float) for k in ("psnr", "ssim", "lpips", "cf_acc", "aa_cos"))
    assert sorted(p.name for p in out.iterdir()) == [
        "drift_curve.json",
        "metrics.json",
        "report.md",
    ]


def test_best_of_n_is_never_worse_than_the_mean_over_samples(world):
    def run(reduce: str) -> dict:
        return evaluate(
            world["ckpt"],
            world["data"],
            "pusht-fast",
            overrides=[f"reduce={reduce}", "samples=3", "num_videos=3", "horizon=3"]
            + ["cf_clips=2", "drift_horizon=2"],
            options=EvalOptions(progress=False, figures=False),
        )

    best, mean = run("best"), run("mean")  # the same seed: the same three samples per clip
    assert best["psnr"] >= mean["psnr"] and best["ssim"] >= mean["ssim"]
    assert best["lpips"] <= mean["lpips"]
    assert best["psnr"] > mean["psnr"]  # three different samples: the best one stands out
    assert best["drift_100"] == mean["drift_100"]  # the latent metrics do not depend on it


# ---------------------------------------------------------------------------------- errors


def test_unknown_protocol_is_a_clear_error(world):
    rc, _, err = _run(str(world["ckpt"]), "--data", str(world["data"]), "--protocol", "bair",
                      "--out", "unused")  # fmt: skip
    assert rc == 2 and "unknown protocol 'bair'" in err and "bair-1-15" in err


def test_checkpoint_without_model_files_names_the_path(world, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, _, err = _run(str(empty), "--data", str(world["data"]), "--out", str(tmp_path / "o"))
    assert rc == 2 and str(empty) in err and "world_model.json" in err
    rc, _, err = _run(str(tmp_path / "nowhere"), "--data", str(world["data"]), "--out", "o")
    assert rc == 2 and "nowhere: checkpoint not found" in err
    # the config without its weights
    half = tmp_path / "half"
    shutil.copytree(world["ckpt"], half)
    (half / "world_model.safetensors").unlink()
    rc, _, err = _run(str(half), "--data", str(world["data"]), "--out", str(tmp_path / "o"))
    assert rc == 2 and str(half / "world_model.safetensors") in err and "not found" in err
    assert not (tmp_path / "o").exists()


def test_dataset_with_another_action_dim_names_the_field(world, tmp_path):
    root = tmp_path / "dim3"
    frames = np.zeros((12, 64, 64, 3), dtype=np.uint8)
    records = [write_episode(root, 0, frames, np.zeros((11, 3), dtype=np.float32))]
    meta = DatasetMeta(
        fps=10.0,
        image_shape=(64, 64, 3),
        action_dim=3,
        action_names=["x", "y", "z"],
        action_low=[-1.0] * 3,
        action_high=[1.0] * 3,
        splits={"train": [], "val": [], "test": [0]},
        episodes=records,
    )
    write_meta(root, meta)
    rc, _, err = _run(str(world["ckpt"]), "--data", str(root), "--out", str(tmp_path / "o"))
    assert rc == 2 and str(root / "meta.json") in err
    assert "field 'action_dim' is 3" in err and "takes 2" in err


def test_bad_batch_size_is_refused(world, tmp_path):
    rc, _, err = _run(str(world["ckpt"]), "--data", str(world["data"]), "--out", str(tmp_path),
                      "--batch-size", "0")  # fmt: skip
    assert rc == 2 and "--batch-size" in err


def test_the_default_protocol_follows_the_data(world, tmp_path):
    """Careless import report I10: a robot-arm store was evaluated and labelled as PushT."""
    from sampo.cli.eval import default_protocol
    from sampo.data.pusht import CollectConfig, collect_pusht
    from sampo.evaluation.protocols import get_protocol

    assert default_protocol(world["data"]) == "generic"  # the tests' square world
    collect_pusht(tmp_path / "pusht", CollectConfig(episodes=2, steps=3, workers=0), progress=False)
    assert default_protocol(tmp_path / "pusht") == "pusht"
    assert "any store" in get_protocol("generic").note
