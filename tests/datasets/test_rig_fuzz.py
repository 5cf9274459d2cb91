"""Fuzzing the rig readers: whatever the bytes, the only error is a FileFormatError naming the file."""

import json
import string

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vocalgrid.datasets import (
    FileFormatError,
    load_rig,
    read_hle_camera,
    read_hle_laser,
    read_rig_json,
    rig_to_dict,
)
from vocalgrid.toolkit.geometry import hle_rig

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(st.text(string.ascii_letters, max_size=6), children, max_size=4)
    ),
    max_leaves=12,
)


def valid_documents():
    p = hle_rig().projector
    return {
        "laser": {
            "Rotation": p.R_cam_from_lpu.tolist(),
            "Translation": p.origin_mm.tolist(),
            "Alpha": p.beam_spacing_rad,
            "Dimensions": [18, 18],
        },
        "camera": {
            "Intrinsic": hle_rig().camera.K.tolist(),
            "DistortionCoefficients": list(hle_rig().camera.distortion),
        },
        "rig": rig_to_dict(hle_rig()),
    }


READERS = {"laser": read_hle_laser, "camera": read_hle_camera, "rig": read_rig_json}


def mutate(document, path_keys, value):
    target = document
    for key in path_keys[:-1]:
        target = target[key]
    target[path_keys[-1]] = value
    return document


def key_paths(document, prefix=()):
    for key, value in document.items():
        yield prefix + (key,)
        if isinstance(value, dict):
            yield from key_paths(value, prefix + (key,))


@FUZZ
@given(kind=st.sampled_from(sorted(READERS)), data=st.data(), value=json_values)
def test_replacing_any_field_gives_a_clear_error_or_a_valid_object(tmp_path, kind, data, value):
    document = valid_documents()[kind]
    keys = data.draw(st.sampled_from(list(key_paths(document))))
    path = tmp_path / f"{kind}.json"
    path.write_text(json.dumps(mutate(document, keys, value)))
    try:
        READERS[kind](path)
    except FileFormatError as error:
        assert error.path == path and str(path) in str(error)


@FUZZ
@given(kind=st.sampled_from(sorted(READERS)), blob=st.binary(max_size=300))
def test_random_bytes_give_a_clear_error(tmp_path, kind, blob):
    path = tmp_path / f"{kind}.json"
    path.write_bytes(blob)
    try:
        READERS[kind](path)
    except FileFormatError as error:
        assert error.path == path


@FUZZ
@given(kind=st.sampled_from(sorted(READERS)), cut=st.floats(0.0, 0.999))
def test_truncated_files_give_a_clear_error(tmp_path, kind, cut):
    text = json.dumps(valid_documents()[kind])
    path = tmp_path / f"{kind}.json"
    path.write_text(text[: int(len(text) * cut)])
    try:
        READERS[kind](path)
    except FileFormatError as error:
        assert error.path == path
    else:
        raise AssertionError("a truncated file was accepted")


@FUZZ
@given(value=json_values)
def test_load_rig_with_a_fuzzed_rig_file(tmp_path, value):
    path = tmp_path / "rig.json"
    path.write_text(
        json.dumps(
            {"format": "vocalgrid.rig", "format_version": "1.0.0", "camera": value, "projector": value}
        )
    )
    try:
        load_rig(path)
    except FileFormatError as error:
        assert error.path == path
    else:
        raise AssertionError("a rig file with a nonsense camera was accepted")
