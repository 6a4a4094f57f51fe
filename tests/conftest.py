import atexit
import dataclasses
import os
import shutil
import tempfile
import types

# Tests run on the CPU; keep XLA from grabbing every core per process.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

from gemsjax.cli import configure_runtime  # noqa: E402

configure_runtime()  # the command line's CPU runtime settings, before JAX starts

from helpers import FAST_XLA_FLAG, FULL_COMPILE, xla_takes  # noqa: E402

_flags = os.environ.get("XLA_FLAGS", "")

FAST_EMITTERS = not FULL_COMPILE and xla_takes(FAST_XLA_FLAG)
if FAST_EMITTERS:
    os.environ["XLA_FLAGS"] = f"{_flags} {FAST_XLA_FLAG}".strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

if not FULL_COMPILE:
    jax.config.update("jax_disable_most_optimizations", True)
jax.devices()  # the CPU client reads XLA_FLAGS now, once
# The compiled programs of this process kept on disk for its lifetime: tests that
# train the same configuration (a run and its resume, a shared tiny run) compile
# it once. One folder per process (xdist worker), since the cache's writes are not
# atomic; subprocesses compile on their own, as a user's command does.
_COMPILE_CACHE = tempfile.mkdtemp(prefix="gemsjax-test-xla-")
atexit.register(shutil.rmtree, _COMPILE_CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", _COMPILE_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
os.environ["XLA_FLAGS"] = _flags  # subprocesses get the command line's settings


@pytest.fixture(autouse=True)
def _optimized_when_marked(request):
    """Every test compiles with XLA's optimisations off and the older CPU fusion
    emitters (same programs, a fraction of the compile time); one marked
    ``optimized`` compiles as a user's run does: the optimisation level of every
    jitted call, and today's fusion emitters for ``Lowered.compile`` (the
    trainer's chunks; XLA_FLAGS keeps the older ones for direct calls)."""
    if FULL_COMPILE or request.node.get_closest_marker("optimized") is None:
        yield
        return
    old = jax.config.values["jax_disable_most_optimizations"]
    jax.config.update("jax_disable_most_optimizations", False)
    compile_ = jax.stages.Lowered.compile

    def compile_as_a_run_does(self, compiler_options=None, **kw):
        today = {"xla_cpu_use_fusion_emitters": True} if FAST_EMITTERS else {}
        return compile_(self, compiler_options={**today, **(compiler_options or {})}, **kw)

    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(jax.stages.Lowered, "compile", compile_as_a_run_does)
            yield
    finally:
        jax.config.update("jax_disable_most_optimizations", old)


def _program_key(cfg):
    """What the compiled programs depend on: not the budget, folder or logging."""
    return dataclasses.replace(
        cfg, steps=1, out=None, resume=None, quiet=True, log_every_chunks=1, epochs_per_chunk=1
    )


@pytest.fixture(scope="module")
def quick():
    """The trainer's initial states and compiled chunks made once per configuration
    for the module: the programs depend on the configuration only, and the tests
    that use it are about the files around them (tests/test_safety.py,
    tests/test_library.py)."""
    from gemsjax import trainer

    real_init, real_chunk = trainer.init_states, trainer.make_chunk
    inits, chunks = {}, {}

    def init_states(learner, seeds):
        key = (_program_key(learner.config), tuple(seeds))
        if key not in inits:
            inits[key] = jax.device_get(real_init(learner, seeds))
        return jax.tree.map(jnp.array, inits[key])  # fresh buffers: a chunk donates them

    def make_chunk(learner, n):
        key = (_program_key(learner.config), n)

        def compile_(states):
            if key not in chunks:
                chunks[key] = real_chunk(learner, n).lower(states).compile()
            return chunks[key]

        return types.SimpleNamespace(
            lower=lambda states: types.SimpleNamespace(compile=lambda: compile_(states))
        )

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trainer, "init_states", init_states)
        mp.setattr(trainer, "make_chunk", make_chunk)
        yield
