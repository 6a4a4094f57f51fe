import contextlib
import dataclasses
import os
import types

# Tests run on the CPU; keep XLA from grabbing every core per process.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

from gemsjax.cli import configure_runtime  # noqa: E402

configure_runtime()  # the command line's CPU runtime settings, before JAX starts

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

FAST_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
"""XLA CPU's older fusion emitters: a third of the compile time of a training chunk
on a small CPU (the MLIR fusion emitters dominate it)."""


@contextlib.contextmanager
def _fast_compiling():
    """XLA's optimisations off, and on the CPU the older fusion emitters for every
    ``Lowered.compile`` (the training chunks)."""
    old = jax.config.values["jax_disable_most_optimizations"]
    jax.config.update("jax_disable_most_optimizations", True)
    options = {}
    if jax.default_backend() == "cpu":
        try:  # an option this XLA no longer knows is left out
            jax.jit(jnp.sin).lower(1.0).compile(compiler_options=FAST_CPU_OPTIONS)
            options = FAST_CPU_OPTIONS
        except jax.errors.JaxRuntimeError:
            pass
    compile_ = jax.stages.Lowered.compile

    def compile_fast(self, compiler_options=None, **kw):
        return compile_(self, compiler_options={**options, **(compiler_options or {})}, **kw)

    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(jax.stages.Lowered, "compile", compile_fast)
            yield
    finally:
        jax.config.update("jax_disable_most_optimizations", old)


@pytest.fixture(scope="module")
def fast_compile():
    """XLA's optimisations off while the end-to-end runs compile (same programs,
    a fraction of the compile time on a small CPU), and on the CPU the older
    fusion emitters for every ``Lowered.compile`` (the training chunks)."""
    with _fast_compiling():
        yield


@pytest.fixture
def fast_compile_here():
    """``fast_compile`` for one test only, in a module whose other tests compare
    optimised programs against references."""
    with _fast_compiling():
        yield


@pytest.fixture(scope="module")
def unoptimized_compile():
    """XLA's optimisations off, with today's fusion emitters: for the SAC runs, whose
    update loop comes out non-finite when the older CPU fusion emitters compile it
    with the optimisations off (both settings alone compile it right; the programs
    ``fast_compile`` serves are unaffected)."""
    old = jax.config.values["jax_disable_most_optimizations"]
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", old)


def _compiled(fn, *args):
    """``fn`` jitted and compiled for ``args`` through ``Lowered.compile`` (so with
    ``fast_compile``'s CPU options)."""
    return jax.jit(fn).lower(*args).compile()


def _program_key(cfg):
    """What the compiled programs depend on: not the budget, folder or logging."""
    return dataclasses.replace(
        cfg, steps=1, out=None, resume=None, quiet=True, log_every_chunks=1, epochs_per_chunk=1
    )


@pytest.fixture(scope="module")
def quick(fast_compile):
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
