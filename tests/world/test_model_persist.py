"""``save_pretrained`` / ``from_pretrained``: the round trip keeps the config, every weight, the
velocity field and a seeded rollout exactly, with the tokenizer bundled (or referenced); a
missing or corrupt file, field, config key or tensor is an error that names the file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from sampo.core.config import load_config
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerConfig
from sampo.world import WorldModel, load_tokenizer
from sampo.world.persist import CONFIG_FILE, TOKENIZER_DIR, WEIGHTS_FILE
from tests.world.testkit import actions, perturb, pyramid, tiny_model

# not the defaults, so that a config falling back to a default shows
OVERRIDES = dict(rope="scale_index", ode_steps=[3, 2, 2, 1], gamma_max=0.7, reward_head=True)


def _tokenizer(seed: int = 0) -> Tokenizer:
    torch.manual_seed(seed)
    cfg = load_config(
        TokenizerConfig,
        overrides=[
            "channels=[8,16,16]",
            "enc_blocks=[0,1,0]",
            "dec_blocks=[0,1,0]",
            "head_channels=4",
            "norm_groups=4",
            "latent_channels=4",
        ],
    )
    tok = perturb(Tokenizer(cfg), std=0.05, seed=seed)  # off the zero-initialised residuals
    tok.latent_mean.copy_(torch.randn(4) * 0.1)
    tok.latent_std.copy_(torch.rand(4) + 0.5)
    return tok.eval()


def _model() -> WorldModel:
    return perturb(tiny_model(seed=3, **OVERRIDES), seed=4).eval()


def _velocity(model):
    g = torch.Generator().manual_seed(0)
    c, s = model.cfg.latent_channels, 2
    side = model.cfg.scales[s]
    lat = pyramid(2, 2, c, seed=1)
    with torch.no_grad():
        out = model.velocity(
            torch.randn(2, c, side, side, generator=g),
            torch.rand(2, generator=g),
            s,
            [z[:, 1] for z in lat[:s]],
            lat[s][:, 0],
            torch.randn(2, model.cfg.planner_dim, generator=g),
            torch.randn(2, 2, generator=g),
        )
    return out.velocity[0], out.control_residual[0]


def _rollout(model, tokenizer):
    g = torch.Generator().manual_seed(9)
    frames = torch.randint(0, 256, (1, 2, 64, 64, 3), dtype=torch.uint8, generator=g)
    return model.rollout(
        frames,
        actions(3, 3, seed=2),
        context_actions=actions(1, 1, seed=3),
        tokenizer=tokenizer,
        seed=11,
    )


@pytest.fixture
def saved(tmp_path) -> tuple[Path, WorldModel, Tokenizer]:
    model, tok = _model(), _tokenizer()
    directory = model.save_pretrained(tmp_path / "wm", tokenizer=tok)
    return Path(directory), model, tok


def test_round_trip_gives_identical_outputs_with_the_tokenizer_bundled(saved):
    directory, model, tok = saved
    assert (directory / TOKENIZER_DIR).is_dir()
    meta = json.loads((directory / CONFIG_FILE).read_text())
    assert meta["tokenizer"]["bundled"] and meta["tokenizer"]["fingerprint"] == tok.fingerprint()

    loaded = WorldModel.from_pretrained(directory)
    assert loaded.cfg == model.cfg and loaded.cfg.rope == "scale_index"
    assert not loaded.training
    ref, got = model.state_dict(), loaded.state_dict()
    assert set(ref) == set(got) and all(torch.equal(ref[k], got[k]) for k in ref)
    for a, b in zip(_velocity(model), _velocity(loaded)):
        assert torch.equal(a, b)
        assert a.abs().max() > 1e-4  # the perturbed control residual is not trivially zero

    tok2 = load_tokenizer(directory)
    assert tok2.fingerprint() == tok.fingerprint()
    a, b = _rollout(model, tok), _rollout(loaded, tok2)
    assert all(torch.equal(x, y) for x, y in zip(a.latents, b.latents))
    assert torch.equal(a.frames, b.frames) and torch.equal(a.rewards, b.rewards)


def test_tokenizer_by_reference_and_without_one(tmp_path):
    model, tok = _model(), _tokenizer()
    tok_dir = tok.save_pretrained(tmp_path / "tok")
    ref = model.save_pretrained(tmp_path / "by-ref", tokenizer_ref=tok_dir)
    assert not (Path(ref) / TOKENIZER_DIR).exists()
    assert load_tokenizer(ref).fingerprint() == tok.fingerprint()
    bare = model.save_pretrained(tmp_path / "bare")
    with pytest.raises(FileNotFoundError, match=f"{CONFIG_FILE}.*'tokenizer'"):
        load_tokenizer(bare)


def test_a_swapped_bundled_tokenizer_is_detected(saved):
    directory, _, _ = saved
    _tokenizer(seed=5).save_pretrained(directory / TOKENIZER_DIR)  # valid, but not the same one
    with pytest.raises(ValueError, match=f"{CONFIG_FILE}.*tokenizer.fingerprint"):
        load_tokenizer(directory)


# ------------------------------------------------------------------ broken directories
def _edit_json(directory: Path, edit) -> None:
    path = directory / CONFIG_FILE
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


def _edit_weights(directory: Path, edit) -> None:
    from safetensors.torch import load_file, save_file

    path = directory / WEIGHTS_FILE
    state = load_file(str(path))
    edit(state)
    save_file(state, str(path))


def _nan(state):
    name = next(k for k in state if k.endswith("eta"))
    state[name] = torch.full_like(state[name], float("nan"))


BROKEN = {
    "weights missing": (lambda d: (d / WEIGHTS_FILE).unlink(), FileNotFoundError, WEIGHTS_FILE),
    "weights garbage": (
        lambda d: (d / WEIGHTS_FILE).write_bytes(b"\x00not safetensors" * 9),
        ValueError,
        f"{WEIGHTS_FILE}: corrupt",
    ),
    "weights truncated": (
        lambda d: (d / WEIGHTS_FILE).write_bytes((d / WEIGHTS_FILE).read_bytes()[:5000]),
        ValueError,
        f"{WEIGHTS_FILE}: corrupt",
    ),
    "tensor missing": (
        lambda d: _edit_weights(d, lambda s: s.pop("renderer.x_proj.weight")),
        ValueError,
        f"{WEIGHTS_FILE}: missing tensors .*renderer.x_proj.weight",
    ),
    "tensor NaN": (lambda d: _edit_weights(d, _nan), ValueError, f"{WEIGHTS_FILE}: tensor .*eta"),
    "config file missing": (lambda d: (d / CONFIG_FILE).unlink(), FileNotFoundError, CONFIG_FILE),
    "config file garbage": (
        lambda d: (d / CONFIG_FILE).write_text("{oops"),
        ValueError,
        f"{CONFIG_FILE}: corrupt",
    ),
    "format tag": (
        lambda d: _edit_json(d, lambda m: m.update(format="other/9")),
        ValueError,
        f"{CONFIG_FILE}: field 'format'",
    ),
    "config field missing": (
        lambda d: _edit_json(d, lambda m: m.pop("config")),
        ValueError,
        f"{CONFIG_FILE}: missing field 'config'",
    ),
    "config key unknown": (
        lambda d: _edit_json(d, lambda m: m["config"].update(warp=3)),
        ValueError,
        f"{CONFIG_FILE}: field 'config'.*warp",
    ),
    "config value bad": (
        lambda d: _edit_json(d, lambda m: m["config"].update(rope="alibi")),
        ValueError,
        f"{CONFIG_FILE}: field 'config'.*rope",
    ),
    "config value mistyped": (
        lambda d: _edit_json(d, lambda m: m["config"].update(planner_dim="wide")),
        ValueError,
        f"{CONFIG_FILE}: field 'config'.*planner_dim",
    ),
    "shape mismatch": (
        lambda d: _edit_json(d, lambda m: m["config"].update(planner_dim=64)),
        ValueError,
        f"{WEIGHTS_FILE}: tensor .* has shape",
    ),
}
# A key missing from the saved config must not silently fall back to the default (the model
# saved with rope=scale_index would load as a pc model, with other outputs and no error).
for key in ("rope", "ode_steps", "gamma_max", "planner_dim"):
    BROKEN[f"config key {key} missing"] = (
        lambda d, key=key: _edit_json(d, lambda m: m["config"].pop(key)),
        ValueError,
        f"{CONFIG_FILE}: field 'config'.*{key}",
    )


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_broken_directory_gives_an_error_naming_the_file(saved, case):
    directory, _, _ = saved
    breaker, error, pattern = BROKEN[case]
    breaker(directory)
    with pytest.raises(error, match=pattern) as info:
        WorldModel.from_pretrained(directory)
    assert str(directory) in str(info.value)  # the full path, not only the file name


def test_a_model_saved_before_a_training_only_option_loads_with_it_off(saved):
    """Files written before ``coarse_noise`` existed lack the key; it only shapes the training
    loss, so they load, with the option off (how they were trained), and predict as before."""
    from sampo.world.persist import TRAINING_ONLY_ADDED

    directory, _, _ = saved
    before = WorldModel.from_pretrained(directory)
    _edit_json(directory, lambda m: [m["config"].pop(k) for k in TRAINING_ONLY_ADDED])
    after = WorldModel.from_pretrained(directory)
    assert after.cfg.coarse_noise == 0.0
    for (name, p), (_, q) in zip(before.state_dict().items(), after.state_dict().items()):
        assert torch.equal(p, q), name


def test_model_dir_says_what_a_wrong_path_is(tmp_path):
    """careless report 2026-12-25 C15: a file, and a run's training checkpoint (final/), get a
    message that says what they are and what to pass instead."""
    from sampo.world.persist import model_dir

    note = tmp_path / "note.txt"
    note.write_text("x")
    with pytest.raises(NotADirectoryError, match="note.txt: a file"):
        model_dir(note)
    run = tmp_path / "run"
    (run / "model").mkdir(parents=True)
    (run / "model" / CONFIG_FILE).write_text("{}")
    (run / "final").mkdir()
    (run / "final" / "state.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match=r"final: a training checkpoint.*run directory"):
        model_dir(run / "final")
    assert model_dir(run) == run / "model"
