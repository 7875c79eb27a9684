"""Each controller class has its own signature: foreign parameters are TypeErrors naming them."""

from __future__ import annotations

import inspect

import gymnasium as gym
import pytest
from conftest import CARTPOLE, PENDULUM

from oasmc_gym.control import LQR, OASMC, OSMC, SMC, ZeroInput

LQR_PARAMS = {"Q", "R", "gain", "discrete"}
SMC_PARAMS = {"lam", "k1", "phi", "switching", "equivalent", "known_disturbance"}
ADAPT_PARAMS = {"mode", "psi1", "psi2", "k1_min", "k1_max", "k1_bounds", "phi_min", "phi_max"}
OWN = {
    LQR: LQR_PARAMS | {"lam"},
    SMC: SMC_PARAMS,
    OSMC: SMC_PARAMS | LQR_PARAMS,
    OASMC: SMC_PARAMS | LQR_PARAMS | ADAPT_PARAMS,
    ZeroInput: {"lam"},
}
ALL = set().union(*OWN.values())


@pytest.mark.parametrize("cls", list(OWN), ids=lambda c: c.__name__)
def test_signature_lists_exactly_the_controllers_parameters_and_documents_them(cls):
    params = inspect.signature(cls).parameters
    assert set(params) - {"env"} == OWN[cls]
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for name, p in params.items() if name != "env")
    doc = inspect.getdoc(cls) or ""
    for name in OWN[cls]:
        assert name in doc, f"{cls.__name__} does not document {name}"


@pytest.mark.parametrize("cls", list(OWN), ids=lambda c: c.__name__)
def test_a_foreign_parameter_is_a_type_error_naming_it(cls):
    env = gym.make(PENDULUM)
    for name in sorted(ALL - OWN[cls]):
        with pytest.raises(TypeError, match=rf"\b{name}\b"):
            cls(env, **{name: 1.0})
        with pytest.raises(TypeError, match=rf"\b{name}\b"):
            cls.from_env(env, **{name: 1.0})
    with pytest.raises(TypeError, match="no_such_thing"):
        cls(env, no_such_thing=1)


def test_the_papers_examples_of_foreign_parameters():
    env = gym.make(CARTPOLE)
    with pytest.raises(TypeError, match="k1"):
        LQR(env, k1=1.0)
    with pytest.raises(TypeError, match="mode"):
        LQR(env, mode="paper")
    with pytest.raises(TypeError, match="psi1"):
        OSMC(env, psi1=9.0)


def test_own_parameters_still_reach_the_core():
    env = gym.make(PENDULUM)
    assert OASMC(env, k1_bounds=(0.0, 5.0), psi1=0.25, mode="paper").params["psi1"] == 0.25
    assert OASMC(env, k1_bounds=(0.0, 5.0)).params["k1_max"] == 5.0
    assert LQR(env, lam=1.0).params["lam"] == [1.0]
    assert ZeroInput(env, lam=3.0).params["lam"] == [3.0]
    assert SMC(env, switching="tanh", phi=0.2).params["switching"] == "tanh"
    assert OSMC(env, discrete=True, k1=1.5).params["k1"] == 1.5
