"""The stored state format (`to_bytes`, and so every pickle of an env, vector env or controller): an 8-byte
tag naming what it holds and the format version; another version, another kind or a damaged tag is a
ValueError that says so; untagged states (written before the tag) are version 1, read for envs and vector
envs (their layout is unchanged) and refused for controllers (version 2 changed theirs)."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

from oasmc_gym import _core
from oasmc_gym.control import OASMC

TAG_LEN = 8
OU = {"kind": "ou", "std": 0.3, "tau": 0.4}


def objects():
    """An env, a vector env and a controller mid-episode, with their cores and the cores' decoders."""
    env = gym.make("OasmcCartPole-v0", disturbance=OU)
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([0.3], dtype=np.float32))
    vec = gym.make_vec("OasmcPendulum-v0", num_envs=3, disturbance=OU)
    vec.reset(seed=1)
    vec.step(np.full((3, 1), 0.5, dtype=np.float32))
    ctrl = OASMC.from_env(env)
    ctrl.predict(env.unwrapped.state.astype(np.float32))
    return {
        "env": (env, env.unwrapped._core, b"E", lambda data: _core.EnvCore.from_bytes("cartpole", data)),
        "batch": (vec, vec._batch, b"B", _core.BatchCore.from_bytes),
        "controller": (ctrl, ctrl._core, b"C", _core.ControllerCore.from_bytes),
    }


KINDS = ["env", "batch", "controller"]


@pytest.mark.parametrize("kind", KINDS)
def test_state_starts_with_the_tag_of_its_kind_and_version(kind):
    """The bytes start with OASMC, the kind's letter, the current version and 0xA5; a pickle carries them."""
    obj, core, letter, decode = objects()[kind]
    data = core.to_bytes()
    assert _core.STATE_VERSION == 2
    assert data[:TAG_LEN] == b"OASMC" + letter + bytes([_core.STATE_VERSION, 0xA5])
    assert data in pickle.dumps(obj)
    assert decode(data).to_bytes() == data


@pytest.mark.parametrize("kind", KINDS)
def test_a_newer_version_is_refused_naming_both_versions(kind):
    """A state of a version this build does not know (a newer oasmc-gym's) is a ValueError naming the version
    found and the one supported, also through pickle."""
    obj, core, _, decode = objects()[kind]
    data = core.to_bytes()
    newer = data[:6] + bytes([_core.STATE_VERSION + 1]) + data[7:]
    reads = "version 2" if kind == "controller" else "versions 1 to 2"
    with pytest.raises(
        ValueError, match=rf"version 3 is not supported \(it was written by a newer oasmc-gym\).* reads {reads} of"
    ):
        decode(newer)
    with pytest.raises(ValueError, match="version 0 is not supported"):
        decode(data[:6] + b"\x00" + data[7:])
    pickled = pickle.dumps(obj)
    assert pickled.count(data) == 1
    with pytest.raises(ValueError, match="version 3 is not supported"):
        pickle.loads(pickled.replace(data, newer))


@pytest.mark.parametrize("kind", KINDS)
def test_a_state_of_another_kind_or_a_damaged_tag_is_refused(kind):
    """Another kind's state, a damaged tag and a cut-short tag are ValueErrors that say which."""
    states = {k: v[1].to_bytes() for k, v in objects().items()}
    decode = objects()[kind][3]
    for other in KINDS:
        if other != kind:
            with pytest.raises(ValueError, match=rf"the state is an? {'vector env' if other == 'batch' else other}"):
                decode(states[other])
    data = states[kind]
    with pytest.raises(ValueError, match="tag is damaged"):
        decode(data[:5] + b"X" + data[6:])  # an unknown kind
    with pytest.raises(ValueError, match="tag is damaged"):
        decode(data[:7] + b"\x00" + data[8:])  # the last byte of the tag
    with pytest.raises(ValueError, match="cut short"):
        decode(b"OASMC" + data[5:6])
    with pytest.raises(ValueError, match="invalid state data"):
        decode(data[:TAG_LEN] + b"\x07 not a state")


@pytest.mark.parametrize("kind", ["env", "batch"])
def test_untagged_states_are_read_as_version_1(kind):
    """A state without the tag (what oasmc-gym wrote before it had one) decodes as version 1 and continues
    exactly like the tagged one."""
    _, core, _, decode = objects()[kind]
    data = core.to_bytes()
    old = decode(data[TAG_LEN:])
    assert old.to_bytes() == data
    a, b = decode(data), copy.copy(old)
    if kind == "env":
        assert [a.step_input(0.7)[0].tobytes() for _ in range(3)] == [b.step_input(0.7)[0].tobytes() for _ in range(3)]
    else:
        acts = np.full((3, 1), -0.4, dtype=np.float32)
        assert a.step(acts)[0].tobytes() == b.step(acts)[0].tobytes()


def test_controllers_of_version_1_are_refused():
    """Version 2 changed the controller's layout (a learned network's odd flag): a controller of version 1,
    tagged or untagged, is refused rather than decoded into something else; envs of version 1 still load."""
    _, core, _, decode = objects()["controller"]
    data = core.to_bytes()
    for old in (data[:6] + b"\x01" + data[7:], data[TAG_LEN:]):
        with pytest.raises(ValueError, match=r"version 1 is not supported: .* reads version 2 of a controller"):
            decode(old)
    env_data = objects()["env"][1].to_bytes()
    assert objects()["env"][3](env_data[:6] + b"\x01" + env_data[7:]).to_bytes() == env_data
