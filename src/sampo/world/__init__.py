"""sampo.world: the SAMPO++ world model of paper section III.

``WorldModel`` (planner, scale-wise flow renderer with ACVF, PC-RoPE, heads), its objectives
(``WorldModel.loss``, eq. 24), the rollout of Algorithm 2 (``WorldModel.rollout``) and
persistence (``save_pretrained`` / ``from_pretrained``). ``Pool_s`` of eq. (7) is
``WorldModel.pool``.
"""

from sampo.world.config import WorldModelConfig
from sampo.world.persist import load_tokenizer
from sampo.world.renderer import VelocityOutput
from sampo.world.rollout import RolloutOutput, fast_bf16_available, inference_autocast
from sampo.world.world_model import NextFrame, WorldModel

__all__ = [
    "NextFrame",
    "RolloutOutput",
    "VelocityOutput",
    "WorldModel",
    "WorldModelConfig",
    "fast_bf16_available",
    "inference_autocast",
    "load_tokenizer",
]
