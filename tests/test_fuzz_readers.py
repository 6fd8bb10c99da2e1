"""Property-based fuzz of the model-file and profile readers: whatever a file holds, the only
error that escapes is ``InputError`` (a message naming the field), and what loads is usable."""

import copy
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from muscleplan import retarget, sim
from muscleplan.errors import InputError
from muscleplan.sim import model_io

BASE = {name: sim.read_toml(model_io.PRESET_DIR / file, "model") for name, file in model_io.PRESETS.items()}

# values a careless or hostile edit puts in a TOML file
VALUES = st.one_of(
    st.integers(-(10**6), 10**6),
    st.sampled_from([0, -1, 5, 1e300, -1e300, 1e-300, math.inf, -math.inf, math.nan, 1e7, 0.5, 2.0]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=6),
    st.lists(st.floats(-10, 10), max_size=4),
    st.lists(st.integers(-3, 3), max_size=3),
    st.just({}),
    st.just([{}]),
    st.just([1, "a"]),
)


def _paths(doc, prefix=()):
    """Every (path, value) in a parsed TOML document."""
    if isinstance(doc, dict):
        for key, value in doc.items():
            yield prefix + (key,), value
            yield from _paths(value, prefix + (key,))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            yield prefix + (i,), value
            yield from _paths(value, prefix + (i,))


def _set(doc, path, value):
    for key in path[:-1]:
        doc = doc[key]
    doc[path[-1]] = value


def _delete(doc, path):
    for key in path[:-1]:
        doc = doc[key]
    del doc[path[-1]]


def _mutate(draw, doc, actions, new_keys=()):
    """1-3 random edits of ``doc``: set a value, delete it, or add one of ``new_keys`` beside it."""
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from([p for p, _ in _paths(doc)]))
        action = draw(st.sampled_from(actions))
        try:
            if action == "set":
                _set(doc, path, copy.deepcopy(draw(VALUES)))
            elif action == "delete":
                _delete(doc, path)
            else:
                _set(doc, path[:-1] + (draw(st.sampled_from(new_keys)),), copy.deepcopy(draw(VALUES)))
        except (TypeError, KeyError, IndexError):
            pass  # the path went through a value that an earlier edit replaced: no edit this time
    return doc


@st.composite
def mutated_models(draw):
    name = draw(st.sampled_from(sorted(BASE)))
    actions = ["set", "set", "set", "delete", "new-key"]
    return _mutate(draw, copy.deepcopy(BASE[name]), actions, ["extra", "muscle", "radius", "mass"])


def _usable(model):
    assert np.all(np.isfinite(model.f_max)) and np.all(model.f_max > 0)
    assert np.all(np.isfinite(model.body_mass)) and np.all(model.body_mass > 0)
    assert 0 < model.gravity <= 100


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_models())
def test_model_reader_raises_only_input_error(doc):
    try:
        model = sim.model_from_dict(copy.deepcopy(doc), origin="fuzz.toml")
    except InputError as exc:
        assert "fuzz.toml" in str(exc)
        return
    _usable(model)


PROFILE = {
    "user": {"height_m": 1.75, "mass_kg": 70.0, "sex": "female"},
    "segments_m": {"thigh": 0.42},
    "strength": {"quadriceps": 0.8},
    "joint_range_deg": {"knee": [0.0, 120.0]},
}


@st.composite
def mutated_profiles(draw):
    return _mutate(draw, copy.deepcopy(PROFILE), ["set", "delete"])


@settings(max_examples=300, deadline=None)
@given(mutated_profiles())
def test_profile_reader_raises_only_input_error(doc):
    try:
        profile = retarget.profile_from_dict(copy.deepcopy(doc), origin="me.toml")
    except InputError as exc:
        assert "me.toml" in str(exc)
        return
    model = retarget.build_user_model(profile)
    _usable(model)
