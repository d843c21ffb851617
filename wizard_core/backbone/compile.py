"""torch.compile for policy training: pi0.5's inner model forward (`PI05Pytorch.forward`, what
the flow-matching loss runs: prefix + suffix through both experts), not the policy's outer
forward, whose `loss.item()` breaks the graph and recompiles on every new loss value.

On the tiny CPU backbone a LoRA step is dominated by per-op overhead (some 550 small matmuls
and 350 elementwise multiplies a step); inductor fuses them: 1.5-1.8x the steps per second (`bench/`,
README). The first compile in a process costs a minute or two on one core and lands in
inductor's on-disk cache; later processes (the next expert worker, the next stage) load it in
seconds. Copies of one policy with the same LoRA layout reuse the compiled code in-process.

Inductor bakes the process's thread count into its CPU kernels (`#pragma omp parallel
num_threads(n)`), but its on-disk cache does not key on it: without a thread count set in its
config, a one-thread expert worker loads the two-thread kernels that pretraining compiled and
runs two OpenMP threads, and two such workers on two cores spend most of their time at OpenMP
barriers (~5x slower). Each compiled call therefore sets `cpp.threads` to the process's
`torch.get_num_threads()`, which is part of the cache key.

The compiled forward is attached for the duration of a `with compiled_forward(...)` block only:
the saved policy, its deep copies and inference stay plain eager modules. (lerobot's own
`PI05Config.compile_model` compiles `forward` and `sample_actions` for good at construction,
before LoRA is attached, and a deep copy would keep calling the original instance's method.)
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

import torch

log = logging.getLogger(__name__)


def compiler_available() -> str | None:
    """None if inductor can build CPU kernels here, else why not (no C++ compiler found)."""
    try:
        from torch._inductor.cpp_builder import get_cpp_compiler

        get_cpp_compiler()
    except Exception as e:  # any failure means: no compiler usable
        return f"{type(e).__name__}: {e}"
    return None


def _inner_model(policy: torch.nn.Module) -> torch.nn.Module:
    from lerobot.policies.pi05.modeling_pi05 import PI05Pytorch

    found = [m for m in policy.modules() if isinstance(m, PI05Pytorch)]
    if len(found) != 1:
        raise TypeError(f"compiled_forward: expected one PI05Pytorch inside {type(policy).__name__}, found {len(found)}")
    return found[0]


@contextlib.contextmanager
def compiled_forward(policy: torch.nn.Module, enabled: bool = True) -> Iterator[bool]:
    """Run pi0.5's inner forward through torch.compile inside the block; yields whether it did.

    Falls back to eager, with a warning, where inductor has no C++ compiler (CPU) to build with
    or its compile fails.
    """
    if not enabled:
        yield False
        return
    if not torch.cuda.is_available() and (why := compiler_available()) is not None:
        log.warning("torch.compile disabled: inductor cannot build CPU kernels here (%s); training runs eager", why)
        yield False
        return
    inner = _inner_model(policy)
    if "forward" in vars(inner):
        raise RuntimeError("compiled_forward: the policy's inner forward is already replaced (nested use?)")
    import torch._inductor.config as inductor_config

    eager = inner.forward
    compiled = torch.compile(eager, dynamic=False)  # the bound method: this instance only
    threads = inductor_config.cpp.threads

    def forward(*args, **kwargs):
        # kernels for this process's thread count (module docstring); the backward compiles later, in the block
        inductor_config.cpp.threads = torch.get_num_threads()
        try:
            return compiled(*args, **kwargs)
        except torch._dynamo.exc.BackendCompilerFailed as e:  # e.g. no Python headers to build with
            log.warning("torch.compile failed (%s); training continues eager", str(e).splitlines()[0][:200])
            inner.forward = eager  # later calls go straight to eager; the `finally` removes it too
            return eager(*args, **kwargs)

    inner.forward = forward
    try:
        yield True
    finally:
        del inner.forward  # back to the class's eager forward
        inductor_config.cpp.threads = threads
