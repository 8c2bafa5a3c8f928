"""The sampler's velocity network through ``torch.compile`` (inductor, weight freezing), one graph
per input shape, with the per-call cost of dynamo's cache lookup cut.

At batch 1 a velocity evaluation of the issue-13 configuration costs 1.5 to 3.5 ms, and dynamo's
cache lookup took about 0.3 ms of it (profiled, docs/speed.md): every call evaluates the full
guards of the cached graphs (one per token count, each guarding dozens of input tensors and
the network's modules) until one matches. Two things make that cheap and keep it sound:

- each :class:`CompiledNet` compiles a function with a code object of its own, so its dynamo
  cache holds only its own network's graphs, not those of every model and dtype compiled in
  the process (dynamo's guards would tell those apart too, at the cost of a longer cache);
- once a shape has compiled and run, later calls of that shape run under
  ``torch.compiler.set_stance(skip_guard_eval_unsafe=True)``, which evaluates only the guards
  that tell the cached graphs apart (here the shapes). The network's weights and attributes are
  never changed after it is built (new weights build a new sampler), which is the condition that
  mode asks for; the one attribute a caller may switch (the residual stream's dtype) gets a
  compiled function of its own per value, and the thread count is part of the key. A shape not
  seen before runs with the full guards and compiles; if dynamo still asks for a recompile
  under the stance, the call is retried with the full guards.

Small CPU batches use inductor's C++ wrapper (at most :data:`CPP_WRAPPER_MAX_BATCH` rows), which
moves the launch loop of a few hundred small kernels out of Python; if it fails to build, the
Python wrapper; if compiling fails altogether, the caller runs eagerly.
"""

from __future__ import annotations

import contextlib
import types
import warnings

import torch

# compiled graphs for at most this many rows (candidates x clips) use inductor's C++ wrapper
CPP_WRAPPER_MAX_BATCH = 8


def _own_code(net):
    """``net(*args)`` as a function with a code object of its own (its own dynamo cache)."""

    def call(*args):
        return net(*args)

    code = call.__code__.replace()  # replace() builds a new code object
    return types.FunctionType(code, call.__globals__, "velocity_net", None, call.__closure__)


def _shape_key(args) -> tuple:
    """What the graph of a call depends on, for a fixed network: the shapes of the noisy latent,
    the context and the time-table row, the packed scale sizes, which optional inputs exist,
    whether autograd records (a graph compiled under ``no_grad`` is frozen and records nothing)
    and whether the latent asks for gradients."""
    x, context, rot, table, preps, head, packed = args
    sizes = None if packed is None else tuple(packed[0])
    has = (rot is None, preps[0] is None, head is None, torch.is_grad_enabled(), x.requires_grad)
    return (tuple(x.shape), tuple(context.shape), tuple(table.shape), sizes, has)


def _skip_guards():
    stance = getattr(torch.compiler, "set_stance", None)
    if stance is None:  # torch < 2.6: full guards
        return contextlib.nullcontext()
    return stance("default", skip_guard_eval_unsafe=True)


class CompiledNet:
    """``torch.compile`` of one :class:`~sampo.world.velocity_net.VelocityNet`; calling it
    returns the network's output, or ``None`` where compiling failed (warned; the caller then
    runs eagerly and stops calling it)."""

    def __init__(self, net) -> None:
        self.net = net
        self._fns: dict = {}  # residual-stream dtype -> compiled function
        self._cpp_ok = True
        self._warm: set = set()  # shape keys that have compiled and run

    def __call__(self, args):
        x = args[0]
        cpp = self._cpp_ok and x.device.type == "cpu" and x.shape[0] <= CPP_WRAPPER_MAX_BATCH
        try:
            return self._call(args, cpp)
        except Exception as exc:  # no compiler, unsupported build: the Python wrapper, else eager
            if cpp:
                self._cpp_ok = False
                self._warm.clear()
                warnings.warn(f"inductor's C++ wrapper failed ({exc!r:.200}); using its Python "
                              "wrapper", stacklevel=3)  # fmt: skip
                return self(args)
            msg = f"torch.compile of the renderer failed ({exc!r:.200}); running eagerly"
            warnings.warn(msg, stacklevel=3)
            return None

    def _compiled(self, stream: torch.dtype):
        """The compiled function for the network's residual-stream dtype, the one attribute a
        caller may switch (benchmarks/fused_stream.py): each stream gets a code object, and a
        cache, of its own, so a switched stream never runs a graph traced for the other,
        whether or not dynamo guards that attribute."""
        fn = self._fns.get(stream)
        if fn is None:
            import torch._dynamo.config as cfg

            for name in ("recompile_limit", "cache_size_limit"):
                if hasattr(cfg, name):
                    setattr(cfg, name, max(getattr(cfg, name), 64))
            # fullgraph: a graph break would compile VelocityNet.forward as a frame of its own,
            # whose code object (and dynamo cache) every sampler shares; it fails over to eager
            fn = torch.compile(_own_code(self.net), dynamic=False, fullgraph=True)
            self._fns[stream] = fn
        return fn

    def _call(self, args, cpp: bool):
        import torch._inductor.config as inductor_config

        stream = self.net.stream
        fn = self._compiled(stream)
        # the thread count is baked into inductor's OpenMP kernels
        key = (_shape_key(args), stream, torch.get_num_threads())
        with inductor_config.patch(freezing=True, cpp_wrapper=cpp):
            if key in self._warm:
                try:
                    with _skip_guards():
                        return fn(*args)
                except RuntimeError as exc:  # dynamo wants a recompile: full guards below
                    if "ecompil" not in str(exc):
                        raise
                    self._warm.discard(key)
            out = fn(*args)
        self._warm.add(key)
        return out
