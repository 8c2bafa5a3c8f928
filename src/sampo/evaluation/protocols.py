"""Evaluation protocols: how many context frames, how far to predict, how many videos and samples.

The standard protocols of the video-prediction papers the SAMPO++ paper compares with (its
Tables I-III), plus PushT, each with a fast variant for CI (``<name>-fast``). Numbers that change
results across papers are explicit fields:

- ``context`` -> ``horizon``: frames given, frames predicted (BAIR 1->15, RoboNet 2->10, ...);
- ``num_videos``: held-out clips evaluated (BAIR: the 256 test videos); ``clips``: ``first``
  takes the first ``context + horizon`` frames of each of ``num_videos`` episodes (the test-set
  convention of the paper benchmarks; several clips per episode only when the split has fewer
  episodes), ``spread`` spreads the clips over every position of every episode;
- ``samples``: stochastic samples per clip, reduced by ``reduce``: ``best`` (best of N per clip,
  the convention of iVideoGPT and SAMPO, N = 100 for BAIR and RoboNet) or ``mean``; #T of
  Table III is ``samples`` for the long-horizon protocols;
- ``fvd_include_context``: whether FVD videos contain the context frames (the BAIR convention of
  FitVid / iVideoGPT feeds context + prediction, 16 frames); PSNR/SSIM/LPIPS never count context;
- ``fvd_samples``: how many of the samples of each clip enter FVD; ``null``: all of them
  (iVideoGPT's evaluation feeds all N samples of every clip against the real clips, so the paper
  presets use null); 1 gives one generated video per real one; FVD is biased by the number of
  videos, so the report states both counts;
- ``lpips_net``: the LPIPS backbone, ``alex`` or ``vgg`` (iVideoGPT's evaluation, whose BAIR and
  RoboNet numbers Table I compares with, uses ``vgg``); values of the two are not comparable.

The world-model-native metrics of section IV-D read:

- ``drift_horizon`` / ``drift_videos``: the self-conditioned rollout of Drift_100 (eq. 33);
- ``cf_clips``: evaluation points for CF Acc, AA_cos, E_s (and as many no-op steps for eq. 32);
- ``cf_chunk``: the chunk length L of CF Acc (eq. 30-31): each point is rolled out L steps under
  the factual and under a mismatched chunk; ``cf_compare``: ``last`` frame or ``mean`` over it;
- ``cf_delta_a``: a pair counts only when ``||a - ã||_2 > cf_delta_a`` (centred actions, over
  the flattened chunk);
- ``aa_min_motion``: AA_cos counts a (step, scale) only when the true pooled latent motion
  ``||Pool_s(z_{t+1}) - Pool_s(z_t)||_2`` exceeds it (delta_z of eq. 16); so does the action gain
  (ours);
- ``gain_chunk`` / ``gain_clips`` / ``gain_min_displacement``: the PushT object gains (ours):
  windows rolled out ``gain_chunk`` steps (null clips: ``cf_clips``), counted when the true
  agent / block moved more than ``gain_min_displacement`` world units (of 512).

A protocol may also be a YAML file whose keys are the fields of :class:`Protocol`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

from sampo.core.config import ConfigError, load_config


@dataclass
class Protocol:
    name: str = "pusht"
    context: int = 2
    horizon: int = 14
    num_videos: int = 64
    samples: int = 1
    reduce: str = "mean"  # mean | best (per clip, over samples)
    fvd_include_context: bool = True
    resolution: int = 64  # 0: any frame size (the generic protocol)
    split: str = "test"
    drift_horizon: int = 100  # steps of the self-conditioned rollout of Drift_100
    drift_videos: int = 8
    cf_clips: int = 64  # clips for CF Acc / AA_cos / No-op Res / E_s
    seeds: list[int] | None = None  # several seeds: mean ± std in the report
    note: str = ""
    fvd_samples: int | None = 1  # samples per clip entering FVD (<= samples); None: all
    cf_chunk: int = 1  # L: steps rolled out under each action chunk for CF Acc
    cf_compare: str = "last"  # last | mean: D+- at the chunk's last frame or over the chunk
    cf_delta_a: float = 0.1  # delta_a: minimum ||a - ã||_2 of a counterfactual pair
    aa_min_motion: float = 0.05  # minimum true pooled motion of a step counted by AA_cos
    lpips_net: str = "alex"  # alex | vgg
    clips: str = "spread"  # first | spread: which windows of the episodes are the videos
    gain_chunk: int = 8  # PushT object gains: steps of the chunk (and 1 step ahead)
    gain_clips: int | None = None  # windows for the PushT object gains; None: cf_clips
    gain_min_displacement: float = 4.0  # world units (of 512) of real motion for a gain window

    @property
    def fvd_samples_used(self) -> int:
        """Samples per clip that enter FVD: ``fvd_samples``, or all ``samples`` when null."""
        return self.samples if self.fvd_samples is None else self.fvd_samples

    def validate(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ConfigError(f"protocol {self.name}: {msg}")

        need(self.context >= 1 and self.horizon >= 1, "context and horizon must be >= 1")
        need(self.samples >= 1 and self.num_videos >= 1, "samples and num_videos must be >= 1")
        need(self.reduce in ("mean", "best"), f"reduce must be mean|best, got {self.reduce!r}")
        need(
            self.fvd_samples is None or 1 <= self.fvd_samples <= self.samples,
            "fvd_samples must be null (all samples) or in [1, samples]",
        )
        need(
            self.drift_horizon >= 1 and self.drift_videos >= 1,
            "drift_horizon and drift_videos must be >= 1",
        )
        need(self.cf_clips >= 1 and self.cf_chunk >= 1, "cf_clips and cf_chunk must be >= 1")
        need(
            self.cf_compare in ("last", "mean"),
            f"cf_compare must be last|mean, got {self.cf_compare!r}",
        )
        need(
            self.cf_delta_a >= 0 and self.aa_min_motion >= 0,
            "cf_delta_a and aa_min_motion must be >= 0",
        )
        need(
            self.gain_chunk >= 2 and (self.gain_clips is None or self.gain_clips >= 1),
            "gain_chunk must be >= 2 and gain_clips null or >= 1",
        )
        need(self.gain_min_displacement >= 0, "gain_min_displacement must be >= 0")
        need(self.clips in ("first", "spread"), f"clips must be first|spread, got {self.clips!r}")
        need(
            self.lpips_net in ("alex", "vgg"),
            f"lpips_net must be alex|vgg, got {self.lpips_net!r}",
        )
        need(self.resolution >= 0, "resolution must be >= 0 (0: any frame size)")
        need(self.seeds is None or len(self.seeds) >= 1, "seeds must be null or non-empty")


PROTOCOLS: dict[str, Protocol] = {
    p.name: p
    for p in [
        Protocol(
            name="bair-1-15",
            clips="first",
            context=1,
            horizon=15,
            num_videos=256,
            samples=100,
            reduce="best",
            fvd_samples=None,
            lpips_net="vgg",
            note="BAIR action-conditioned 64x64, Table I (best of 100, 256 test videos)",
        ),
        Protocol(
            name="bair-2-28",
            clips="first",
            context=2,
            horizon=28,
            num_videos=256,
            samples=10,
            reduce="best",
            fvd_samples=None,
            note="BAIR long horizon, Table III standard (#T = 10)",
        ),
        Protocol(
            name="bair-2-48",
            clips="first",
            context=2,
            horizon=48,
            num_videos=256,
            samples=10,
            reduce="best",
            fvd_samples=None,
            note="BAIR extended, Table III (#T = 10)",
        ),
        Protocol(
            name="robonet-2-10",
            clips="first",
            context=2,
            horizon=10,
            num_videos=256,
            samples=100,
            reduce="best",
            fvd_samples=None,
            lpips_net="vgg",
            note="RoboNet 64x64 (or 256 with resolution=256), Table I (best of 100)",
        ),
        Protocol(
            name="cityscapes-2-28",
            clips="first",
            context=2,
            horizon=28,
            num_videos=256,
            samples=10,
            reduce="best",
            fvd_samples=None,
            resolution=128,
            note="Cityscapes action-free 128x128, Table III (#T = 10)",
        ),
        Protocol(
            name="1x-2-10",
            clips="first",
            context=2,
            horizon=10,
            num_videos=256,
            samples=1,
            reduce="mean",
            resolution=256,
            note="1X World Model 256x256, Table II",
        ),
        Protocol(
            name="pusht",
            context=2,
            horizon=14,
            num_videos=64,
            samples=4,
            reduce="mean",
            # CF Acc is a proportion: 64 points leave a standard error of ~4.5 points at 85 %,
            # 256 about 2.2; one-step rollouts are cheap at 64x64
            cf_clips=256,
            note="PushT 64x64 held-out test episodes (sampo's built-in default)",
        ),
    ]
}

# the PushT protocol's numbers for any store, at its own frame size (sampo eval's default there)
PROTOCOLS["generic"] = replace(
    PROTOCOLS["pusht"],
    name="generic",
    resolution=0,
    note="held-out test episodes of any store, at its own frame size (sampo's default for data "
    "that is not PushT; the PushT protocol's numbers)",
)


def fast_variant(p: Protocol) -> Protocol:
    """A CI-sized copy: few videos, few samples, short drift rollout."""
    samples = min(p.samples, 2)
    return replace(
        p,
        name=f"{p.name}-fast",
        num_videos=min(p.num_videos, 8),
        samples=samples,
        fvd_samples=None if p.fvd_samples is None else min(p.fvd_samples, samples),
        drift_horizon=min(p.drift_horizon, 20),
        drift_videos=min(p.drift_videos, 2),
        cf_clips=min(p.cf_clips, 16),
        note=f"fast variant of {p.name} for CI",
    )


PROTOCOLS.update({f"{k}-fast": fast_variant(v) for k, v in list(PROTOCOLS.items())})


def get_protocol(name: str, overrides: list[str] | None = None) -> Protocol:
    """A shipped protocol by name, or a YAML file of Protocol fields; then key=value overrides."""
    if name in PROTOCOLS:
        return load_config(Protocol, base=asdict(PROTOCOLS[name]), overrides=overrides)
    if Path(name).suffix in (".yaml", ".yml"):
        if not Path(name).exists():
            raise ConfigError(f"protocol file {name} not found")
        return load_config(Protocol, preset=name, overrides=overrides)
    raise ConfigError(f"unknown protocol {name!r}; shipped: {', '.join(sorted(PROTOCOLS))}")
