"""sampo: SAMPO++, an action-controlled world model for embodied agents, in PyTorch."""

__version__ = "0.1.0"


def pretrained(name: str = "pusht", device: str = "cpu"):
    """A world model shipped inside the package, loaded and checked against its model card:
    ``model, tokenizer = sampo.pretrained("pusht")``, or keep the object for ``.meta``,
    ``.card`` and ``.env()`` (see :mod:`sampo.control.pretrained`)."""
    from sampo.control.pretrained import pretrained as _load

    return _load(name, device)
