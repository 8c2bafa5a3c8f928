"""``sampo play``: steer the agent inside the world model from a web page
(:mod:`sampo.apps.play.server`, :mod:`sampo.apps.play.session`, the page ``page.html``)."""

from __future__ import annotations

import ipaddress
import socket
from pathlib import Path

from sampo.apps.play.session import PlaySession, PlayWorld

__all__ = ["PlaySession", "PlayWorld", "load_play_world", "serve"]


def load_play_world(checkpoint=None, data=None, ode_steps=None, dtype=None,
                    agent: str = "detector", inference=()) -> PlayWorld:  # fmt: skip
    """The model of ``checkpoint`` (default: the shipped one, see
    :func:`sampo.control.pretrained.resolve_checkpoint`) with the dataset it plays in: the
    shipped model's own metadata, or the episode store ``data`` (needed for a checkpoint that
    has none; its held-out episodes give the contexts outside PushT). ``ode_steps``: per scale;
    by default a shipped model's ``play.ode_steps`` (the fewest steps that its card measured as
    losing nothing, see :func:`sampo.apps.ship.fewer_ode_steps`), else the model's own.
    ``inference``: ``model.KEY=VALUE`` options of the model, as ``sampo eval`` takes them."""
    from sampo.control.pretrained import CARD_FILE, read_dataset_info, resolve_checkpoint
    from sampo.control.world_spec import load_world
    from sampo.core.io import read_json
    from sampo.data.store import EpisodeStore
    from sampo.world.config import check_ode_steps
    from sampo.world.persist import model_dir

    ckpt = resolve_checkpoint(checkpoint)
    model, tok = load_world(ckpt, inference=inference)
    check_ode_steps(ode_steps, model.cfg)
    card_path = Path(ckpt) / CARD_FILE
    given = any(str(i).startswith("model.ode_steps") for i in inference)
    if not ode_steps and not given and card_path.exists():  # a shipped model's play setting
        ode_steps = ((read_json(card_path, "model card") or {}).get("play") or {}).get("ode_steps")
    info = read_dataset_info(model_dir(ckpt))
    store = EpisodeStore.open(data) if data else None
    if store is None and info is None:
        raise ValueError(f"--data: {ckpt} carries no dataset metadata; give its episode store")
    meta = store.meta if store is not None else info[0]
    mean = std = None
    if info is not None and len(info[1]):
        mean, std = info[1], info[2]
    name = (
        Path(ckpt).name if checkpoint is None or str(checkpoint).startswith("pretrained:") else ""
    )
    if agent not in ("detector", "head"):
        raise ValueError(f"--agent: must be detector or head, got {agent!r}")
    w = PlayWorld(model, tok, meta, store, mean, std, list(ode_steps or []), dtype, name, agent)
    if not w.pusht and store is None:
        raise ValueError("--data: a model outside PushT starts from held-out episodes; give them")
    return w


def bind(host: str = "127.0.0.1", port: int = 0) -> socket.socket:
    """A listening socket (``port=0``: a free one)."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(16)
    sock.setblocking(False)
    return sock


def serve(world: PlayWorld, host: str = "127.0.0.1", port: int = 8765, **options) -> None:
    """Serve the page until interrupted; prints the address (``port=0`` picks a free one)."""
    from aiohttp import web

    from sampo.apps.play.server import make_app

    sock = bind(host, port)
    h, p = sock.getsockname()[:2]
    shown = f"[{h}]" if ":" in h else h
    print(f"sampo play: serving http://{shown}:{p}/  (Ctrl-C stops)", flush=True)
    if not ipaddress.ip_address(h).is_loopback:
        print(f"sampo play: warning: {h} is reachable from other machines", flush=True)
    web.run_app(make_app(world, **options), sock=sock, print=None, access_log=None)
