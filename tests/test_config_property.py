"""Property: the configuration loader accepts a document or refuses it with one ConfigError.

Random TOML documents (the schema's tables and keys, random keys among them)
with random values (integers, floats including NaN, inf and extremes, text,
booleans, lists, tables) go through :func:`octoarm.io.config.load_config`; it
must return a :class:`~octoarm.io.config.Config` or raise
:class:`~octoarm.io.config.ConfigError`, never any other exception. Random
text that is not TOML must be a ConfigError too.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from octoarm.io.config import Config, ConfigError, load_config

#: The schema's tables and some of their keys, so most documents reach the value checks.
KEYS = {
    "arm": ["n_segments", "length_m", "width_base_m", "width_tip_m", "shape", "baumgarte_omega",
            "drag_velocity"],
    "activation": ["kind", "values", "speed_m_s", "amplitude"],
    "simulation": ["duration_s", "output_dt_s", "rtol", "max_step_s", "atol_position_m"],
    "probe": ["force_n", "interval_s", "n_directions"],
    "initial": ["posture", "radius_m", "straight_length_m", "bend_angle_deg"],
}

numbers = st.one_of(
    st.integers(min_value=-10**6, max_value=10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, 3, 0.0, 1e-300, 1e300, -0.0, 0.5, 1.5, 1e-15]),
)
values = st.one_of(
    numbers,
    st.booleans(),
    st.text(max_size=8),
    st.sampled_from(["constant", "wave", "bent", "straight", "square", "tapered", "node"]),
    st.lists(numbers, max_size=4),
)


@st.composite
def documents(draw):
    doc = {}
    for table in draw(st.lists(st.sampled_from(sorted(KEYS)), unique=True, max_size=5)):
        keys = draw(st.lists(st.sampled_from(KEYS[table] + ["unknown_key"]), unique=True,
                             max_size=4))
        doc[table] = {k: draw(values) for k in keys}
    if draw(st.booleans()):
        doc[draw(st.text(min_size=1, max_size=6))] = draw(values)
    return doc


def _load(text: str):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "random.toml"
        path.write_text(text, encoding="utf-8")
        return load_config(path)


def _only_config_error(text: str) -> None:
    try:
        result = _load(text)
    except ConfigError as error:
        assert str(error).strip()  # a message, naming the key or the file
        return
    assert isinstance(result, Config)


SETTINGS = settings(max_examples=80, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(documents())
def test_random_documents_are_accepted_or_refused_with_config_error(doc):
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):  # NaN keys etc. that TOML cannot write
        return
    _only_config_error(text)


@SETTINGS
@given(st.text(max_size=80))
def test_random_text_is_accepted_or_refused_with_config_error(text):
    _only_config_error(text)
