"""experiments/profile_train.py's reading of a compiled module: each matmul's FLOPs from the HLO's
shapes (as fusions and as bare dots), the JAX operation each instruction came from, and the
phase that puts it in."""
import pathlib
import sys

import jax
import jax.numpy as jnp
import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"


@pytest.fixture(scope="module")
def profile_train():
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(EXPERIMENTS))
        import profile_train
    return profile_train


def test_matmul_flops_and_origins_come_from_the_compiled_module(profile_train):
    def loss(w, x):
        hidden = jnp.tanh(x @ w)  # (6, 5) @ (5, 7): 2 * 6 * 5 * 7 FLOPs forward
        return jnp.sum(jnp.einsum("bij,bjk->bik", hidden.reshape(2, 3, 7), hidden.reshape(2, 7, 3)))

    compiled = jax.jit(jax.grad(loss)).lower(jnp.ones((5, 7)), jnp.ones((6, 5))).compile()
    op_names, flops = profile_train.hlo_facts(compiled.as_text())
    # One forward matmul (x @ w: 2*6*5*7 FLOPs); the forward einsum is dead code, since the
    # gradient of a sum of products needs only the factors. Backward: the gradient of w
    # (x^T @ dhidden, 420 FLOPs again) and the einsum's two input gradients (2*2*3*3*7 each).
    by_phase = sorted((profile_train.phase_of(op_names[name]), value) for name, value in flops.items())
    assert by_phase == [("backward", 252), ("backward", 252), ("backward", 420), ("forward", 420)]


@pytest.mark.parametrize("op_name, phase", [
    ("jit(train_step)/jvp(RobustDancer)/RobustDancer.predict/generator/block_0/ffn_in/dot_general", "forward"),
    ("jit(train_step)/transpose(jvp(RobustDancer))/RobustDancer.predict/ffn_in/dot_general", "backward"),
    ("jit(train_step)/jvp()/while/body/closed_call/RobustDancer.predict/embed/dot_general", "self-fed steps"),
    ("jit(train_step)/add", "optimiser and the rest"),
])
def test_phases(profile_train, op_name, phase):
    assert profile_train.phase_of(op_name) == phase
