"""sampo.control: the world model as a learned simulator (paper section III-F, eq. 25-27).

- :class:`WorldModelEnv` / :class:`WorldModelVectorEnv`: Gymnasium environments imagined by a
  trained world model (one or N in one batched pass);
- :mod:`sampo.control.policies`: the policy protocol and adapters (callable, Gymnasium-style,
  LeRobot-style);
- :func:`run_closed_loop`: chunked closed-loop execution and the trajectory score J(pi);
- :mod:`sampo.control.mpc`: CEM / MPPI over action sequences and a receding-horizon controller,
  scoring with :class:`WorldModelScorer` (or any batched score function);
- :class:`VP2Predictor`: the VP² benchmark's video-prediction interface;
- ``gym.make("sampo/WorldModel-v0", checkpoint=...)`` / ``gym.make_vec(..., num_envs=N)``: the
  environments under Gymnasium's registry (:mod:`sampo.control.registration`).
"""

from sampo.control.closed_loop import Trajectory, discounted_return, run_closed_loop
from sampo.control.latent_score import WorldModelScorer
from sampo.control.mpc import (
    CPU_DEFAULTS,
    VP2_DEFAULTS,
    MPCController,
    PlannerConfig,
    PlanResult,
    optimize,
)
from sampo.control.policies import CallablePolicy, GymPolicy, LeRobotPolicy, Policy
from sampo.control.registration import ENV_ID, make_env, make_vector_env, register_envs
from sampo.control.stepper import LatentStepper
from sampo.control.vector_env import WorldModelVectorEnv
from sampo.control.vp2 import VP2Predictor
from sampo.control.world_env import WorldModelEnv
from sampo.control.world_spec import WorldEnvConfig, load_world

register_envs()

__all__ = [
    "CPU_DEFAULTS",
    "ENV_ID",
    "CallablePolicy",
    "GymPolicy",
    "LatentStepper",
    "LeRobotPolicy",
    "MPCController",
    "PlanResult",
    "PlannerConfig",
    "Policy",
    "Trajectory",
    "VP2Predictor",
    "VP2_DEFAULTS",
    "WorldEnvConfig",
    "WorldModelEnv",
    "WorldModelScorer",
    "WorldModelVectorEnv",
    "discounted_return",
    "load_world",
    "make_env",
    "make_vector_env",
    "optimize",
    "run_closed_loop",
]
