"""The rows of ``sampo reproduce table5`` (:mod:`sampo.apps.table5`): each one configuration of
the world model in the paper's Table V layout (history, action control, coordinates, rollout
training, objective), with the flags that make it; the conference model SAMPO first
(``family="sampo"``: ``model.family=sampo`` on its own VQ tokenizer); the metric columns; and
the paper's Table V numbers, the reference directions of the row-by-row comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

from sampo.apps.sampo_baseline import ROW as SAMPO_ROW

TEACHER_FORCED = ["rollout.enabled=false"]


@dataclass(frozen=True)
class Row:
    key: str
    label: str
    history: str
    control: str
    coordinates: str
    rollout: str
    objective: str
    overrides: tuple[str, ...]
    family: str = "sampo++"  # "sampo": the conference model, on its own VQ tokenizer


_PASSIVE = ("model.action_mode=adaln", "model.rope=scale_index", "model.lambda_noop=0.0",
            "model.lambda_cf=0.0", *TEACHER_FORCED)  # fmt: skip
TABLE5_ROWS: list[Row] = [
    Row(SAMPO_ROW, "SAMPO (conference)", "single", "affine (adaLN)", "legacy", "teacher-forced",
        "CE (next-scale)", (), family="sampo"),
    Row("continuous_renderer", "Continuous renderer", "single", "passive cond.", "legacy",
        "teacher-forced", "—", ("model.planner=single", *_PASSIVE)),
    Row("temporal_planner", "+ temporal planner", "multi", "passive cond.", "legacy",
        "teacher-forced", "—", _PASSIVE),
    Row("acvf", "+ ACVF", "multi", "ACVF", "legacy", "teacher-forced", "—",
        ("model.rope=scale_index", "model.lambda_noop=0.0", "model.lambda_cf=0.0",
         *TEACHER_FORCED)),
    Row("noop_calibration", "+ no-op calibration", "multi", "ACVF", "legacy", "teacher-forced",
        "L_noop", ("model.rope=scale_index", "model.lambda_cf=0.0", *TEACHER_FORCED)),
    Row("counterfactual", "+ counterfactual action", "multi", "ACVF", "legacy", "teacher-forced",
        "L_noop + L_cf", ("model.rope=scale_index", *TEACHER_FORCED)),
    Row("pc_rope", "+ PC-RoPE", "multi", "ACVF", "PC-RoPE", "teacher-forced", "L_noop + L_cf",
        tuple(TEACHER_FORCED)),
    Row("sampo_pp", "SAMPO++", "multi", "ACVF", "PC-RoPE", "rollout-aware",
        "L_noop + L_cf + L_roll", ()),
]  # fmt: skip
ROWS = {r.key: r for r in TABLE5_ROWS}

# metric key -> (column title, True when higher is better)
METRICS = {
    "fvd": ("FVD", False),
    "psnr": ("PSNR", True),
    "ssim": ("SSIM", True),
    "lpips": ("LPIPS", False),
    "aa_cos": ("AA_cos", True),
    "action_gain": ("action gain", None),  # ours: best at 1, not monotone
    "cf_acc": ("CF Acc (%)", True),
    "noop_res": ("No-op Res (%)", False),
    "drift_100": ("Drift_100", False),
}
# Table V of the paper (FVD_48, AA_cos, CF Acc, No-op Res, Drift_100): the reference directions
PAPER = {
    "continuous_renderer": {"fvd": 92.5, "aa_cos": 0.50, "cf_acc": 71.0, "noop_res": 20.0,
                            "drift_100": 0.74},
    "temporal_planner": {"fvd": 84.0, "aa_cos": 0.57, "cf_acc": 75.0, "noop_res": 17.0,
                         "drift_100": 0.62},
    "acvf": {"fvd": 78.5, "aa_cos": 0.71, "cf_acc": 87.0, "noop_res": 7.0, "drift_100": 0.55},
    "noop_calibration": {"fvd": 76.8, "aa_cos": 0.73, "cf_acc": 88.0, "noop_res": 3.0,
                         "drift_100": 0.53},
    "counterfactual": {"fvd": 74.2, "aa_cos": 0.78, "cf_acc": 93.0, "noop_res": 3.0,
                       "drift_100": 0.50},
    "pc_rope": {"fvd": 69.0, "aa_cos": 0.79, "cf_acc": 93.0, "noop_res": 3.0, "drift_100": 0.39},
    "sampo_pp": {"fvd": 64.8, "aa_cos": 0.81, "cf_acc": 94.0, "noop_res": 2.0, "drift_100": 0.28},
}  # fmt: skip
