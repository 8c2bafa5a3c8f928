"""Few-step distillation of the flow sampler (``sampo.world.distill``, ours): the student's loss
reads the same sampler every command uses, training closes the gap to the teacher's many-step
frames, only the renderer changes, and ``sampo distill`` writes a model every command loads."""

from __future__ import annotations

import json

import pytest
import torch

from sampo.cli import main
from sampo.core.config import ConfigError
from sampo.world import WorldModel
from sampo.world.distill import DistillConfig, distill_loss, make_student, swap_actions
from sampo.world.distill_run import load_distill_config
from tests.helpers.tiny_world import tiny_model as tiny_world_model
from tests.helpers.tiny_world import tiny_tokenizer, write_square_store
from tests.world.testkit import actions, perturb, pyramid, tiny_model


def _teacher(steps=(4, 4, 4, 4), **overrides) -> WorldModel:
    teacher = perturb(tiny_model(ode_steps=list(steps), **overrides), std=0.2).eval()
    return teacher.requires_grad_(False)


@pytest.mark.parametrize(
    "options",
    [{}, {"flow_target": "delta", "renderer_history": 2, "sample_temperature": 0.0},
     {"sample_temperature": 0.5, "action_mode": "adaln"}],
)  # fmt: skip
def test_a_student_with_the_teachers_steps_has_zero_loss(options):
    # the loss unrolls the student's Euler steps with all scales in one renderer call; with
    # the teacher's own step count that must be exactly the teacher's sampler (Algorithm 2),
    # for either flow target, a longer renderer history and a scaled initial noise
    teacher = _teacher(**options)
    student = make_student(teacher, steps=4).eval()
    lat, act = pyramid(2, 4, seed=3), actions(2, 3, seed=4)
    loss, terms = distill_loss(student, teacher, lat, act, DistillConfig(steps=4, swap=0.5))
    assert loss.item() < 1e-10, terms
    # one step is not: the gap the distillation closes
    one = make_student(teacher, steps=1).eval()
    loss1, _ = distill_loss(one, teacher, lat, act, DistillConfig(steps=1, swap=0.0))
    assert loss1.item() > 1e-4


def test_a_guided_teachers_student_samples_unguided():
    # the targets are the guided teacher's frames; guiding the student again would apply
    # the guidance twice
    teacher = _teacher(action_guidance=2.0)
    student = make_student(teacher, steps=4).eval()
    assert student.cfg.action_guidance == 1.0 and student.cfg.ode_steps == [4] * 4
    lat, act = pyramid(2, 3, seed=3), actions(2, 2, seed=4)
    guided, _ = distill_loss(student, teacher, lat, act, DistillConfig(steps=4, swap=0.0))
    assert guided.item() > 1e-6  # the unguided field differs from the guided teacher's
    plain = _teacher()
    loss, _ = distill_loss(make_student(plain, 4).eval(), plain, lat, act, DistillConfig(steps=4))
    assert loss.item() < 1e-10


def test_distillation_closes_the_gap_and_changes_only_the_renderer():
    teacher = _teacher()
    student = make_student(teacher, steps=1)
    state = student.state_dict().items()
    frozen = {k: v.clone() for k, v in state if not k.startswith("renderer.")}
    lat, act = pyramid(3, 4, seed=7), actions(3, 3, seed=8)
    cfg = DistillConfig(steps=1, swap=0.0)
    g = torch.Generator().manual_seed(0)
    before, _ = distill_loss(student, teacher, lat, act, cfg, torch.Generator().manual_seed(1))
    opt = torch.optim.Adam([p for p in student.parameters() if p.requires_grad], lr=3e-3)
    for _ in range(60):
        loss, _ = distill_loss(student, teacher, lat, act, cfg, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after, _ = distill_loss(student, teacher, lat, act, cfg, torch.Generator().manual_seed(1))
    assert after.item() < 0.3 * before.item(), (before.item(), after.item())
    for k, v in student.state_dict().items():
        if k in frozen:
            assert torch.equal(v, frozen[k]), k
    # what was trained is what the sampler runs: the student's own one-step sample of the
    # coarsest scale (no coarser condition) is the teacher's within the distilled error
    b, t = lat[0].shape[:2]
    with torch.no_grad():
        states = teacher.planner(lat, act)
        st = [h[:, 0] for h in states]
        hist = [z[:, :1] for z in lat]  # (B, 1, C, H, W): renderer_history 1
        gn = torch.Generator().manual_seed(2)
        noise = [torch.randn(b, 4, s, s, generator=gn) for s in (1, 2, 4, 8)]
        a0 = act[:, 0]
        y = teacher.sample_next(st, hist, a0, noise=noise).latents[0]
        y1 = student.eval().sample_next(st, hist, a0, noise=noise).latents[0]
        y0 = make_student(teacher, 1).eval().sample_next(st, hist, a0, noise=noise).latents[0]
    assert (y1 - y).pow(2).mean() < 0.5 * (y0 - y).pow(2).mean()


def test_swap_actions_replaces_a_share_of_the_rows_by_other_rows():
    a = torch.arange(40.0).view(20, 2)
    assert torch.equal(swap_actions(a, 0.0), a)
    out = swap_actions(a, 1.0, torch.Generator().manual_seed(0))
    rows = {tuple(r) for r in a.tolist()}
    assert all(tuple(r) in rows for r in out.tolist()) and not torch.equal(out, a)
    half = swap_actions(a, 0.5, torch.Generator().manual_seed(0))
    assert 0 < (half != a).any(1).sum() < 20


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="distill.steps"):
        load_distill_config(None, ["distill.steps=0"])
    with pytest.raises(ConfigError, match="swap"):
        load_distill_config(None, ["distill.swap=1.5"])
    with pytest.raises(ConfigError, match="keys start with"):
        load_distill_config(None, ["model.ode_steps=[1,1,1,1]"])
    with pytest.raises(ConfigError, match="teacher_steps"):
        DistillConfig(teacher_steps=[4, 4]).validate(num_scales=4)


TINY_RUN = [
    "train.steps=3", "train.batch_size=2", "train.warmup_steps=1", "train.log_every=1",
    "train.eval_every=0", "train.tensorboard=false", "train.progress=false",
    "train.precision=fp32", "train.time_budget_minutes=0", "data.horizon=2",
    "data.eval_split=test", "data.eval_clips=2",
]  # fmt: skip


def test_sampo_distill_writes_a_one_step_model_and_resumes(tmp_path, capsys):
    # a teacher off its (partly zero) initialisation, whose velocity is not zero everywhere
    teacher = tmp_path / "teacher"
    perturb(tiny_world_model(), std=0.05).save_pretrained(teacher, tokenizer=tiny_tokenizer())
    data = write_square_store(tmp_path / "data", episodes=4, length=10)
    out = tmp_path / "student"
    argv = ["distill", str(teacher), "--data", str(data), "--out", str(out), *TINY_RUN]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "completed"
    model = WorldModel.from_pretrained(out / "model")
    assert model.cfg.ode_steps == [1] * model.cfg.num_scales
    record = json.loads((out / "model" / "distilled.json").read_text())
    assert record["teacher"] == str(teacher.resolve()) and record["steps"] == 1
    src = WorldModel.from_pretrained(teacher).state_dict()
    for k, v in model.state_dict().items():  # planner, pooling, heads: the teacher's
        if not k.startswith("renderer."):
            assert torch.allclose(v, src[k], atol=1e-6), k
    # and the renderer learned something
    assert any(not torch.equal(v, src[k]) for k, v in model.state_dict().items()
               if k.startswith("renderer."))  # fmt: skip
    # the same command again finds the run complete and trains nothing more
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["step"] == 3
    # a typo in an override is a one-line error (exit 2), not a traceback
    assert main([*argv[:-1], "distill.stepz=2"]) == 2
    assert "stepz" in capsys.readouterr().err


def test_planning_never_runs_a_model_at_more_steps_than_its_own():
    from sampo.evaluation.mpc_eval import planning_steps

    student = make_student(tiny_model(ode_steps=[8, 8, 6, 6]), steps=1)
    assert planning_steps([2, 2, 2, 2], student) == [1, 1, 1, 1]  # a one-step student
    assert planning_steps([2, 2, 2, 2], tiny_model(ode_steps=[8, 8, 6, 6])) == [2, 2, 2, 2]
    assert planning_steps([2, 2, 2, 2], tiny_model(ode_steps=[1, 2, 4, 4])) == [1, 2, 2, 2]
    assert planning_steps([], student) is None  # the model's own
