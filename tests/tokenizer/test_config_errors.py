"""A tokenizer config error names the key as it is overridden (``model.*`` of train-tokenizer)
and gives a value that fits (careless import report I14)."""

from __future__ import annotations

import pytest

from sampo.core.config import ConfigError, load_config
from sampo.tokenizer.config import TokenizerConfig, TokenizerTrainConfig


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["image_size=128"], "model.scales: finest scale 8 must equal the base latent side 16 "
                             "(e.g. [1, 2, 4, 8, 16])"),
        (["downsample=16"], "model.channels: needs one entry per resolution level"),
    ],
)  # fmt: skip
def test_errors_name_the_overridable_key_and_a_value_that_fits(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):  # fmt: skip
        load_config(TokenizerConfig, overrides=overrides)
    fixed = load_config(TokenizerConfig, overrides=["image_size=128", "scales=[1,2,4,8,16]"])
    assert fixed.latent_size == 16


def test_a_train_config_key_is_named_without_a_prefix():
    with pytest.raises(ConfigError, match="^edge_weight: must be >= 0"):
        load_config(TokenizerTrainConfig, overrides=["edge_weight=-1"])
