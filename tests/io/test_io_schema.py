"""The shipped JSON Schemas: one per message type, draft 2020-12, exact to the spec."""

from __future__ import annotations

import json
from importlib import resources

import pytest

from rfgraph.errors import RecordError
from rfgraph.io.schema import schema, schema_bytes, validator
from rfgraph.model import SCHEMA_NAMES

Q = [0.0, 0.0, 0.0, 1.0]

VALID = {
    "rfgraph.Odometry": {"stamp": 1.0, "drone": "d1", "position": [0, 0, 0], "orientation": Q},
    "rfgraph.Tdoa": {
        "stamp": 1.0,
        "emitter": "e1",
        "receiver_a": "d1",
        "receiver_b": "d2",
        "tdoa": -1e-7,
        "sigma": 1e-9,
    },
    "rfgraph.Range": {"stamp": 1.0, "drone": "d1", "emitter": "e1", "range": 5, "sigma": 0.1},
    "rfgraph.Altitude": {"stamp": 1.0, "drone": "d1", "altitude": -2.0, "sigma": 0.1},
    "rfgraph.PosePrior": {
        "stamp": 0.0,
        "drone": "d1",
        "position": [0, 0, 0],
        "orientation": Q,
        "sigma_position": 0.1,
        "sigma_rotation": [0.01, 0.01, 0.1],
    },
    "rfgraph.EmitterPrior": {
        "stamp": 0.0,
        "emitter": "e1",
        "position": [1, 2, 3],
        "sigma": [None, 5.0, None],
    },
    "rfgraph.Truth": {"stamp": 0.0, "drone": "d1", "position": [1, 2, 3]},
    "rfgraph.Fdoa": {
        "stamp": 0.0,
        "emitter": "e0",
        "receiver_a": "d1",
        "receiver_b": "d2",
        "fdoa": -3.2,
        "sigma": 0.1,
        "carrier": 433e6,
    },
}


def with_(name: str, **changes: object) -> dict:
    obj = dict(VALID[name])
    for key, value in changes.items():
        if value is ...:
            del obj[key]
        else:
            obj[key] = value
    return obj


def test_one_schema_file_per_message_type_ships_as_package_data():
    files = {p.name for p in (resources.files("rfgraph.io") / "schemas").iterdir()}
    assert files == {f"{name}.json" for name in SCHEMA_NAMES}
    for name in SCHEMA_NAMES:
        s = json.loads(schema_bytes(name))
        assert s["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        assert s["title"] == name


def test_schemas_are_valid_draft_2020_12():
    jsonschema = pytest.importorskip("jsonschema")
    for name in SCHEMA_NAMES:
        jsonschema.Draft202012Validator.check_schema(schema(name))


@pytest.mark.parametrize("name", sorted(VALID))
def test_the_spec_examples_are_valid(name):
    validator(name)(VALID[name])


def test_required_fields_per_the_spec():
    required = {name: sorted(schema(name)["required"]) for name in SCHEMA_NAMES}
    assert required == {
        "rfgraph.Odometry": ["drone", "orientation", "position", "stamp"],
        "rfgraph.Tdoa": ["emitter", "receiver_a", "receiver_b", "sigma", "stamp", "tdoa"],
        "rfgraph.Range": ["drone", "range", "sigma", "stamp"],
        "rfgraph.Altitude": ["altitude", "drone", "sigma", "stamp"],
        "rfgraph.PosePrior": [
            "drone",
            "orientation",
            "position",
            "sigma_position",
            "sigma_rotation",
            "stamp",
        ],
        "rfgraph.EmitterPrior": ["emitter", "position", "sigma", "stamp"],
        "rfgraph.Truth": ["position", "stamp"],
        "rfgraph.Clock": [
            "drift_density",
            "drift_sigma",
            "drone",
            "offset_density",
            "offset_sigma",
            "stamp",
        ],
        "rfgraph.ClockOffset": ["drone", "offset", "sigma", "stamp"],
        "rfgraph.Fdoa": [
            "carrier",
            "emitter",
            "fdoa",
            "receiver_a",
            "receiver_b",
            "sigma",
            "stamp",
        ],
    }


@pytest.mark.parametrize("sigma", [0.1, 1, [0.1, 0.2, 0.3]])
@pytest.mark.parametrize("field", ["sigma_position", "sigma_rotation"])
def test_a_sigma_is_a_number_or_a_list_of_three(field, sigma):
    validator("rfgraph.Odometry")(with_("rfgraph.Odometry", **{field: sigma}))
    validator("rfgraph.PosePrior")(with_("rfgraph.PosePrior", **{field: sigma}))


@pytest.mark.parametrize("sigma", [0.05, [0.05, 0.05, 0.1]])
def test_odometry_velocity_fields_v1_2(sigma):
    validator("rfgraph.Odometry")(
        with_("rfgraph.Odometry", velocity=[1.0, 0.0, -0.5], sigma_velocity=sigma)
    )
    for bad in ({"velocity": [1.0, 2.0]}, {"sigma_velocity": 0.0}, {"sigma_velocity": [1, 2]}):
        with pytest.raises(RecordError):
            validator("rfgraph.Odometry")(with_("rfgraph.Odometry", **bad))


@pytest.mark.parametrize(
    ("sigma", "reason"),
    [
        ([0.1, 0.2], "sigma_position must contain at least 3 items"),
        ([0.1, 0.2, 0.3, 0.4], "sigma_position must contain less than or equal to 3 items"),
        (0, "sigma_position must be bigger than 0"),
        ([0.1, -1, 0.1], "sigma_position[1] must be bigger than 0"),
        ([0.1, None, 0.1], "sigma_position[1] must be number"),
        (None, "sigma_position must be number or array"),
        ("0.1", "sigma_position must be number or array"),
    ],
)
def test_bad_sigmas_are_refused_with_the_field_named(sigma, reason):
    with pytest.raises(RecordError) as err:
        validator("rfgraph.Odometry")(with_("rfgraph.Odometry", sigma_position=sigma))
    assert str(err.value) == reason


def test_null_sigma_entries_only_in_emitter_prior():
    validator("rfgraph.EmitterPrior")(with_("rfgraph.EmitterPrior", sigma=[None, None, 1.0]))
    with pytest.raises(RecordError, match=r"sigma\[0\] must be bigger than 0"):
        validator("rfgraph.EmitterPrior")(with_("rfgraph.EmitterPrior", sigma=[0, None, 1.0]))
    with pytest.raises(RecordError, match="sigma must be number"):
        validator("rfgraph.Range")(with_("rfgraph.Range", sigma=None))


@pytest.mark.parametrize(
    ("name", "changes", "reason"),
    [
        ("rfgraph.Range", {"emitter": ...}, "needs exactly one of emitter or peer"),
        ("rfgraph.Range", {"peer": "d2"}, "needs exactly one of emitter or peer"),
        ("rfgraph.Truth", {"drone": ...}, "needs exactly one of drone or emitter"),
        ("rfgraph.Truth", {"emitter": "e1"}, "needs exactly one of drone or emitter"),
    ],
)
def test_exactly_one_of(name, changes, reason):
    with pytest.raises(RecordError) as err:
        validator(name)(with_(name, **changes))
    assert str(err.value) == reason


def test_range_to_a_peer_and_truth_of_an_emitter_are_valid():
    validator("rfgraph.Range")(with_("rfgraph.Range", emitter=..., peer="d2"))
    validator("rfgraph.Truth")(with_("rfgraph.Truth", drone=..., emitter="e1", orientation=Q))


@pytest.mark.parametrize(
    ("name", "changes", "reason"),
    [
        ("rfgraph.Tdoa", {"stamp": ...}, "missing field stamp"),
        ("rfgraph.Range", {"stamp": ..., "emitter": ...}, "missing field stamp"),
        ("rfgraph.Altitude", {"stamp": "12"}, "stamp must be number"),
        ("rfgraph.Altitude", {"stamp": True}, "stamp must be number"),
        ("rfgraph.Altitude", {"drone": ""}, "drone must be longer than or equal to 1 characters"),
        ("rfgraph.Altitude", {"drone": 7}, "drone must be string"),
        ("rfgraph.Range", {"range": -1}, "range must be bigger than or equal to 0"),
        ("rfgraph.Odometry", {"position": [0, 0]}, "position must contain at least 3 items"),
        (
            "rfgraph.Odometry",
            {"orientation": [0, 0, 1]},
            "orientation must contain at least 4 items",
        ),
        ("rfgraph.Tdoa", {"sigma": 0}, "sigma must be bigger than 0"),
    ],
)
def test_schema_violations_name_the_field(name, changes, reason):
    with pytest.raises(RecordError) as err:
        validator(name)(with_(name, **changes))
    assert str(err.value) == reason


@pytest.mark.parametrize("obj", [[1, 2], "x", 3, None])
def test_a_message_that_is_not_an_object(obj):
    with pytest.raises(RecordError, match="not a JSON object"):
        validator("rfgraph.Tdoa")(obj)


def test_unknown_schema_name():
    with pytest.raises(KeyError):
        schema_bytes("rfgraph.Doppler")
