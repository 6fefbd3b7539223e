"""File I/O at the stage boundaries: PLY and EXR round trips, stable bytes, clear errors."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.io.exr import ExrError, read_exr, write_exr
from pipeline.io.ply import PlyError, ply_bytes, read_ply, write_ply


def test_ply_round_trip_keeps_fields_dtypes_and_faces(tmp_path):
    rng = np.random.default_rng(0)
    fields = {"x": rng.normal(size=5).astype(np.float32), "rest_x": rng.normal(size=5),
              "label": np.arange(5, dtype=np.int32)}
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    write_ply(tmp_path / "m.ply", fields, faces)
    got, got_faces = read_ply(tmp_path / "m.ply")
    assert list(got) == list(fields)
    for k in fields:
        assert got[k].dtype == fields[k].dtype
        np.testing.assert_array_equal(got[k], fields[k])
    np.testing.assert_array_equal(got_faces, faces)
    assert ply_bytes(fields, faces) == (tmp_path / "m.ply").read_bytes()  # no time stamps


def test_truncated_ply_is_a_ply_error(tmp_path):
    data = ply_bytes({"x": np.zeros(4, np.float32)}, np.array([[0, 1, 2], [1, 2, 3]]))
    (tmp_path / "t.ply").write_bytes(data[:-7])
    with pytest.raises(PlyError, match="truncated or malformed"):
        read_ply(tmp_path / "t.ply")
    (tmp_path / "n.ply").write_bytes(b"not a ply\n")
    with pytest.raises(PlyError, match="not a PLY file"):
        read_ply(tmp_path / "n.ply")


def test_exr_round_trip_with_header_and_identical_bytes(tmp_path):
    a = np.random.default_rng(1).random((3, 4)).astype(np.float32)
    write_exr(tmp_path / "a.exr", {"Y": a}, {"tearsheet_crack": "7"})
    write_exr(tmp_path / "b.exr", {"Y": a}, {"tearsheet_crack": "7"})
    channels, header = read_exr(tmp_path / "a.exr")
    np.testing.assert_array_equal(channels["Y"], a)
    assert header["tearsheet_crack"] == "7"
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()
    assert not list(tmp_path.glob(".*.tmp"))


def test_missing_or_broken_exr_is_an_exr_error(tmp_path):
    with pytest.raises(ExrError, match="no such EXR file"):
        read_exr(tmp_path / "none.exr")
    (tmp_path / "bad.exr").write_bytes(b"garbage")
    with pytest.raises(ExrError, match="cannot read EXR"):
        read_exr(tmp_path / "bad.exr")


def test_record_json_is_the_same_data_one_line_per_crack():
    import json

    from pipeline.io.atomic import record_json

    record = {"step": 3, "cracks": [{"id": 0, "sides": [[1, 2], [3, 4]]}, {"id": 1, "sides": []}],
              "sheet": [0.297, 0.21], "empty": []}
    text = record_json(record).decode()
    assert json.loads(text) == record
    # braces, one line per key, and the two cracks and the closing bracket of their list
    assert text.endswith("}\n") and len(text.splitlines()) == 2 + len(record) + 3
    assert record_json(record) == record_json(dict(reversed(list(record.items()))))  # sorted keys
