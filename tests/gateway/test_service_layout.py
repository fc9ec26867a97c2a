"""The daemon's layout: a preset, or a JSON layout file read by gateway.layout_file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gateway.config import parse_config
from gateway.service import ServiceError, load_layout


def test_a_layout_file_gives_its_array(tmp_path: Path) -> None:
    path = tmp_path / "rig.json"
    path.write_text(
        json.dumps(
            {
                "labels": ["a", "b", "c", "d"],
                "vectors": [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]],
            }
        )
    )
    array = load_layout(parse_config({"layout": {"file": str(path)}}))
    assert array.labels == ("a", "b", "c", "d") and array.name == "rig"


def test_a_bad_layout_file_is_one_line_naming_the_key(tmp_path: Path) -> None:
    path = tmp_path / "rig.json"
    path.write_text(json.dumps({"labels": ["a"], "vectors": [[1, 0, 0]], "colour": "red"}))
    with pytest.raises(
        ServiceError, match=r"^layout\.file: layout .*rig\.json: unknown key 'colour'"
    ):
        load_layout(parse_config({"layout": {"file": str(path)}}))


def test_the_preset_when_no_file_is_given() -> None:
    assert load_layout(parse_config({"layout": {"preset": "seed-6"}})).name == "seed-6"
