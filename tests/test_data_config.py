"""The data: config section validates its values and names the bad key."""

import pytest

from sato_jax.config import load_config
from sato_jax.config_schema import ConfigError


@pytest.mark.parametrize(
    "override, message",
    [
        ("data.seed=-1", "data.seed"),
        ("data.eval_fraction=1.0", "eval_fraction"),
        ("data.window=1", "data.window"),
        ("data.procedural.families=[teapot]", "teapot"),
        ("data.filters.min_faces=20000", "min_faces"),
        ("data.source=directory", "data.path"),
        ("data.path=/nonexistent", "data.path='/nonexistent' is set but data.source is 'procedural'"),
        ("data.filters.count_faces_as=quads", "count_faces_as"),
    ],
)
def test_bad_data_values_are_config_errors_naming_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, overrides=[override])


def test_tiny_config_uses_procedural_data_with_relaxed_face_filters():
    data = load_config("configs/tiny.yaml").data
    assert data.source == "procedural" and data.filters.min_faces == 100 and data.filters.max_faces == 3000
    assert data.window <= 1024 and data.num_points <= 4096
