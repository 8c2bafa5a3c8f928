"""The messages a ``sampo play`` page may send, and their checks.

Every message is one JSON object of at most :data:`MAX_MESSAGE_BYTES` bytes with a ``type``:

- ``{"type": "target", "x": X, "y": Y}``: PushT, the point the agent should go to, in the
  simulator's world units (0 .. 512 on both axes, x right, y down);
- ``{"type": "action", "values": [a_1, ..., a_A]}``: any action space, raw units within the
  dataset's bounds;
- ``{"type": "reset", "seed": S}`` (S an integer in 0 .. 2**31 - 1, optional);
- ``{"type": "pause"}`` / ``{"type": "resume"}``;
- ``{"type": "record", "on": true | false}``: start recording, or stop and receive the mp4;
- ``{"type": "real", "on": true | false}``: drive the real simulator beside the model (PushT).

Numbers must be finite and within their bounds; anything else is refused with a
:class:`BadMessage` whose text goes back to the page. :class:`RateLimit` is a token bucket: a
connection may send ``rate`` messages per second on average, ``burst`` at once.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

MAX_MESSAGE_BYTES = 1024
MAX_SEED = 2**31 - 1
WORLD = 512.0  # gym-pusht's world, both axes


class BadMessage(ValueError):
    """A message the server refuses (the connection stays open)."""


@dataclass
class Command:
    type: str
    target: tuple[float, float] | None = None
    values: list[float] | None = None
    seed: int | None = None
    on: bool | None = None


def _number(x, name: str, lo: float, hi: float) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise BadMessage(f"{name}: expected a number, got {type(x).__name__}")
    x = float(x)
    if not math.isfinite(x):
        raise BadMessage(f"{name}: must be finite")
    if not lo <= x <= hi:
        raise BadMessage(f"{name}: {x:g} is outside [{lo:g}, {hi:g}]")
    return x


def parse(text: str | bytes, low: list[float], high: list[float], pusht: bool) -> Command:
    """Check one message against the session's action space (bounds ``low`` .. ``high``)."""
    if isinstance(text, bytes):
        raise BadMessage("messages must be JSON text")
    if len(text.encode("utf-8")) > MAX_MESSAGE_BYTES:
        raise BadMessage(f"message longer than {MAX_MESSAGE_BYTES} bytes")
    try:
        d = json.loads(text)
    except json.JSONDecodeError:
        raise BadMessage("message is not valid JSON") from None
    if not isinstance(d, dict) or not isinstance(d.get("type"), str):
        raise BadMessage("message must be an object with a 'type'")
    kind = d["type"]
    if kind == "target":
        if not pusht:
            raise BadMessage("target: this model's actions are not PushT targets; send 'action'")
        return Command(kind, target=(_number(d.get("x"), "x", 0.0, WORLD),
                                     _number(d.get("y"), "y", 0.0, WORLD)))  # fmt: skip
    if kind == "action":
        v = d.get("values")
        if not isinstance(v, list) or len(v) != len(low):
            raise BadMessage(f"values: expected a list of {len(low)} numbers")
        bounds = zip(v, low, high)
        return Command(kind, values=[_number(x, f"values[{i}]", lo, hi)
                                     for i, (x, lo, hi) in enumerate(bounds)])  # fmt: skip
    if kind == "reset":
        seed = d.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)
                                 or not 0 <= seed <= MAX_SEED):  # fmt: skip
            raise BadMessage(f"seed: expected an integer in [0, {MAX_SEED}]")
        return Command(kind, seed=seed)
    if kind in ("pause", "resume"):
        return Command(kind)
    if kind in ("record", "real"):
        if not isinstance(d.get("on"), bool):
            raise BadMessage(f"{kind}: 'on' must be true or false")
        return Command(kind, on=d["on"])
    raise BadMessage(f"unknown message type {kind[:40]!r}")


class RateLimit:
    """Token bucket: ``rate`` messages per second on average, at most ``burst`` at once."""

    def __init__(self, rate: float = 60.0, burst: float = 120.0, clock=time.monotonic):
        self.rate, self.burst, self.clock = rate, burst, clock
        self.tokens, self.last = burst, clock()
        self.refused = 0

    def allow(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.refused += 1
        return False
