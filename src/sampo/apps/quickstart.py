"""``sampo quickstart``: the main job on the built-in PushT default, end to end.

Stages, each a plain function of its own module and each resumable (rerunning the command skips
finished stages and continues an interrupted one from its last checkpoint):

1. ``data``: collect PushT episodes from the real ``gym-pusht`` simulator (``collect`` section of
   the preset, ``collect.*`` overrides and ``--episodes`` / ``--seed`` on top);
2. ``tokenizer``: train the continuous pyramidal tokenizer (``tokenizer`` section);
3. ``latents``: encode every frame into the latent cache;
4. ``world``: train the SAMPO++ world model on the cache (``model`` / ``train`` / ``data``);
5. ``eval``: ``sampo eval`` on the held-out test episodes (protocol ``pusht``, or ``--protocol``).

Overrides take ``section.key=value`` on the preset's sections (``train.steps=500``,
``tokenizer.train.steps=300``; :mod:`sampo.apps.quickstart_config`).
Everything lands in ``--out`` (default ``runs/quickstart``); ``OUT/quickstart.json`` collects the
results of every stage (written after each one). The default preset ``pusht-quick`` is sized for
a 2-core CPU: about 15 minutes of tokenizer and 20 of world-model training.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from sampo.apps.quickstart_config import PRESET, preset_record, quickstart_configs
from sampo.core.io import atomic_write_json, file_sha256, read_json
from sampo.core.lock import locks_dir
from sampo.core.outdir import check_quickstart_dir

MODEL_WEIGHTS = "world_model.safetensors"  # in OUT/world/model

__all__ = ["PRESET", "build_inputs", "one_step_check", "quickstart"]


@locks_dir("out", "sampo quickstart")
def quickstart(
    out: str | Path = "runs/quickstart",
    episodes: int | None = None,
    seed: int | None = None,
    preset: str = PRESET,
    protocol: str = "pusht",
    progress: bool = True,
    overrides: list[str] | None = None,
) -> dict[str, Any]:
    """Run the whole pipeline into ``out``; returns (and writes to OUT/quickstart.json) the results
    of each stage. ``overrides``: ``section.key=value`` on the preset
    (:mod:`sampo.apps.quickstart_config`)."""
    from sampo.evaluation.evaluate import EvalOptions, evaluate
    from sampo.evaluation.protocols import get_protocol
    from sampo.tokenizer.train import TrainingInterrupted
    from sampo.world.train import train_world_model

    out = Path(out)
    check_quickstart_dir(out)
    # Read every section first: a typo in the preset or an override fails here, before any work.
    cfgs = quickstart_configs(preset, overrides, episodes, seed)
    world_cfg = cfgs.world
    if not progress:  # --quiet: no bar from the world model's training either
        world_cfg.train.progress = False
    get_protocol(protocol)
    results: dict[str, Any] = {
        "preset": preset_record(preset), "overrides": list(overrides or []),
        "protocol": protocol, "out": str(out.resolve()),
    }  # fmt: skip
    summary_path = out / "quickstart.json"
    # an earlier run's summary, read before this run's stages rewrite it
    earlier = read_json(summary_path, "quickstart summary") if summary_path.exists() else {}

    def stage(name: str, started: float, value: Any) -> None:
        results[name] = value
        results.setdefault("seconds", {})[name] = round(time.time() - started, 1)
        atomic_write_json(summary_path, results)

    def banner(text: str) -> None:
        print(f"\n== quickstart: {text}", flush=True)

    cache = _build(out, cfgs.collect, cfgs.tokenizer, cfgs.encode, progress, banner, stage)

    t = time.time()
    banner(f"4/5 train the world model -> {out / 'world'}")
    res = train_world_model(
        out / "data", out / "world", out / "tokenizer", world_cfg, cache=out / "latents"
    )
    if res.status == "interrupted":  # the CLI: "interrupted" / "terminated", exit 130 / 143
        raise TrainingInterrupted(
            f"{out / 'world'}: world-model training stopped at step {res.step} "
            f"({res.stop_reason}); its checkpoint is written: rerun the same command to resume",
            res,
        )
    if res.status != "completed":
        raise RuntimeError(
            f"world-model training ended with status {res.status!r} at step {res.step}; "
            "rerun the same command to resume"
        )
    stage("world", t, {"status": res.status, "step": res.step, "final_loss": res.final_loss,
                       "clips_per_s": res.clips_per_s, "eval": res.eval})  # fmt: skip

    t = time.time()
    done = _finished_eval(out, earlier, protocol)
    if done is not None:  # rerun of a finished quickstart: the report is already there
        banner(f"5/5 evaluate: done before for this model, skipped ({out / 'eval'})")
        stage("eval", t, done)
        print(json.dumps(results["eval"], indent=2, default=str))
        return results
    banner(f"5/5 evaluate on held-out episodes (protocol {protocol}) -> {out / 'eval'}")
    metrics = evaluate(
        out / "world", out / "data", protocol, out / "eval",
        options=EvalOptions(progress=progress), latents=out / "latents",
    )  # fmt: skip
    evaluated = {k: metrics.get(k) for k in
                 ("psnr", "ssim", "lpips", "fvd", "aa_cos", "action_gain", "cf_acc", "noop_res",
                  "noop_exact_zero_share", "drift_100", "agent_gain_1", "agent_gain_8",
                  "block_gain_1", "block_gain_8", "notes")}  # fmt: skip
    evaluated["one_step_test"] = one_step_check(out, world_cfg.data, cache)
    evaluated["model_sha256"] = file_sha256(out / "world" / "model" / MODEL_WEIGHTS)
    stage("eval", t, evaluated)
    banner(f"done: report {out / 'eval' / 'report.md'}, summary {summary_path}")
    print(json.dumps(results["eval"], indent=2, default=str))
    return results


def _finished_eval(out: Path, prev: dict, protocol: str) -> dict[str, Any] | None:
    """The eval results of an earlier run of this quickstart (its summary ``prev``), when it has
    them for this protocol and these world-model weights (their SHA-256) and the report is
    there; else None."""
    ev, weights = prev.get("eval"), out / "world" / "model" / MODEL_WEIGHTS
    if not (isinstance(ev, dict) and (out / "eval" / "metrics.json").exists() and weights.exists()):
        return None
    same = prev.get("protocol") == protocol and ev.get("model_sha256") == file_sha256(weights)
    return ev if same else None


def one_step_check(out: Path, data_cfg, cache) -> dict[str, float]:
    """One-step PSNR against the copy-last-frame baseline and CF Acc (chunks of
    ``data.cf_chunk`` actions) on the held-out test episodes: the checks of ``sampo train``'s
    periodic evaluation, on the test split."""
    import torch

    from sampo.data.store import EpisodeStore
    from sampo.world import WorldModel
    from sampo.world.checks import WorldEval
    from sampo.world.persist import load_tokenizer

    model = WorldModel.from_pretrained(out / "world" / "model").eval()
    tok = load_tokenizer(out / "world" / "model")
    store = EpisodeStore.open(out / "data")
    checks = WorldEval(store, tok, "test", data_cfg.context, 1, clips=256, latents=cache,
                       cf_chunk=data_cfg.cf_chunk)  # fmt: skip
    with torch.no_grad():
        return checks.eval_fn(model, 0)


def _build(out: Path, collect_cfg, tok_cfg, enc_cfg, progress: bool, banner, stage):
    """Stages 1-3 (data, tokenizer, latent cache) into ``out``; returns the latent cache.
    ``banner(text)`` announces a stage, ``stage(name, started, result)`` records a finished one."""
    import torch

    from sampo.data.pusht import collect_pusht
    from sampo.data.store import EpisodeStore
    from sampo.data.summary import format_summary
    from sampo.tokenizer.autoencoder import Tokenizer
    from sampo.tokenizer.cache import encode_dataset
    from sampo.tokenizer.train import train_tokenizer

    t = time.time()
    banner(f"1/5 collect {collect_cfg.episodes} PushT episodes -> {out / 'data'}")
    summary = collect_pusht(out / "data", collect_cfg, progress=progress)
    print(format_summary(summary))
    stage("data", t, summary)

    t = time.time()
    banner(f"2/5 train the tokenizer -> {out / 'tokenizer'}")
    tok_metrics = train_tokenizer(out / "data", out / "tokenizer", tok_cfg, progress=progress)
    print(f"tokenizer: held-out PSNR {tok_metrics['psnr']:.2f} dB, SSIM {tok_metrics['ssim']:.4f}")
    stage("tokenizer", t, tok_metrics)

    t = time.time()
    banner(f"3/5 encode the latent cache -> {out / 'latents'}")
    tokenizer = Tokenizer.from_pretrained(out / "tokenizer" / "tokenizer")
    store = EpisodeStore.open(out / "data")
    with torch.inference_mode():
        cache = encode_dataset(tokenizer, store, out / "latents", enc_cfg.batch_size,
                               progress=progress)  # fmt: skip
    stage("latents", t, {k: cache.header.get(k) for k in ("frames", "frames_per_second")})
    return cache


def build_inputs(out: str | Path, preset: str = PRESET, progress: bool = True) -> dict[str, Path]:
    """The data, tokenizer and latent cache of the quickstart (stages 1-3) into ``out``, resumable:
    what other pipelines (``sampo reproduce table5``) share between their runs."""
    out = Path(out)
    cfgs = quickstart_configs(preset)

    def banner(text: str) -> None:
        print(f"\n== {text}", flush=True)

    _build(out, cfgs.collect, cfgs.tokenizer, cfgs.encode, progress, banner, lambda *_: None)
    return {"data": out / "data", "tokenizer": out / "tokenizer", "latents": out / "latents"}
