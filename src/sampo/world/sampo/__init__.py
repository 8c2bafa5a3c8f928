"""sampo.world.sampo: the conference model SAMPO, a reproducible baseline (``model.family=sampo``).

Discrete next-scale prediction over the tokens of the multi-scale VQ tokenizer
(``sampo.tokenizer.vq``), a single temporal state, adaLN action conditioning and motion prompts
from classical optical flow; see ``docs/sampo_baseline.md``.
"""

from sampo.world.sampo.config import SampoConfig, SampoTrainConfig, sampo_config_like
from sampo.world.sampo.model import SampoModel

__all__ = ["SampoConfig", "SampoModel", "SampoTrainConfig", "sampo_config_like"]
