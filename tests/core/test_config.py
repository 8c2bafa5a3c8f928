"""Typed configs: presets, overrides, and errors that name the key."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from sampo.core.config import ConfigError, list_presets, load_config


@dataclass
class Inner:
    rate: float = 0.1
    names: list[str] = field(default_factory=lambda: ["a"])


@dataclass
class Outer:
    steps: int = 10
    mode: str = "fast"
    inner: Inner = field(default_factory=Inner)

    def validate(self) -> None:
        if self.mode not in ("fast", "slow"):
            raise ConfigError(f"mode must be fast or slow, got {self.mode!r}")


def test_overrides_and_presets(tmp_path):
    preset = tmp_path / "p.yaml"
    preset.write_text("main:\n  steps: 20\n  inner:\n    rate: 0.5\n")
    cfg = load_config(Outer, preset=str(preset), section="main", overrides=["inner.names=[x,y]"])
    assert cfg.steps == 20 and cfg.inner.rate == 0.5 and cfg.inner.names == ["x", "y"]
    assert isinstance(cfg, Outer) and isinstance(cfg.inner, Inner)


@pytest.mark.parametrize(
    "override, key",
    [
        ("stpes=3", "stpes"),
        ("steps=many", "steps"),
        ("inner.rat=1", "inner.rat"),
        ("inner.rate=fast", "inner.rate"),
    ],
)
def test_bad_overrides_name_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(Outer, overrides=[override])


def test_a_far_typo_lists_the_keys_and_a_scalar_for_a_list_says_so():
    with pytest.raises(ConfigError, match=r"'inner.zzz'.*the keys of inner: names, rate$"):
        load_config(Outer, overrides=["inner.zzz=1"])
    with pytest.raises(ConfigError, match=r"'inner.names': must be a list, written \[a,b,...\]"):
        load_config(Outer, overrides=["inner.names=abc"])


def test_bad_preset_and_validation(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(Outer, preset=str(bad))
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config(Outer, preset="no-such-preset")
    with pytest.raises(ConfigError, match=r"--preset .*nosuch.yaml: file not found"):
        load_config(Outer, preset=str(tmp_path / "nosuch.yaml"))
    with pytest.raises(ConfigError, match="mode must be"):
        load_config(Outer, overrides=["mode=medium"])
    with pytest.raises(ConfigError, match="key=value"):
        load_config(Outer, overrides=["steps"])


def test_shipped_presets_parse():
    import yaml

    from sampo.core.config import preset_dir

    for name in list_presets():
        assert isinstance(yaml.safe_load((preset_dir() / f"{name}.yaml").read_text()), dict)


def test_every_section_of_every_shipped_preset_loads_into_its_config():
    """A typo in a shipped preset would only surface when a user runs that command."""
    from sampo.core.config import read_preset
    from sampo.data.pusht import CollectConfig
    from sampo.evaluation.protocols import get_protocol
    from sampo.tokenizer.cache import EncodeConfig
    from sampo.tokenizer.config import TokenizerTrainConfig
    from sampo.world.train import load_world_config

    names = list_presets()
    assert {"pusht-quick", "bair-64", "robonet-64", "robonet-256", "1x-256"} <= set(names)
    for name in names:
        raw = read_preset(name)
        if "distill" in raw:  # a preset of `sampo distill` (a trained model is its input)
            from sampo.world.distill_run import SECTIONS, load_distill_config

            assert set(raw) <= set(SECTIONS)
            load_distill_config(name)
            continue
        sections = {"collect", "tokenizer", "encode", "model", "train", "data", "rollout", "eval"}
        assert set(raw) <= sections
        if "collect" in raw:
            load_config(CollectConfig, preset=name, section="collect")
        tok = load_config(TokenizerTrainConfig, preset=name, section="tokenizer")
        load_config(EncodeConfig, preset=name, section="encode")
        world = load_world_config(name)
        # the world model's latent geometry is the tokenizer's
        assert list(world.model.scales) == list(tok.model.scales)
        assert world.model.latent_channels == tok.model.latent_channels
        assert world.data.context + world.data.horizon >= 2
    # the GPU presets train on the windows of their benchmark's protocol
    for preset, protocol in (("bair-64", "bair-1-15"), ("robonet-64", "robonet-2-10"),
                             ("1x-256", "1x-2-10")):  # fmt: skip
        d, p = load_world_config(preset).data, get_protocol(protocol)
        assert (d.context, d.horizon) == (p.context, p.horizon)
