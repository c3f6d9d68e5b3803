"""Cluster map JSON files: good maps load, bad ones are RbmInputErrors naming the entry."""
import json

import pytest

from rbm_addon.cluster_map import load_cluster_map
from rbm_addon.errors import RbmInputError


def write(tmp_path, text):
    path = tmp_path / "map.json"
    path.write_text(text, encoding="utf-8")
    return path


def test_loads_a_map(tmp_path):
    m = {"chest": ["C1", "C2", "C3"], "head": ["H1", "H2", "H3", "H4"]}
    assert load_cluster_map(write(tmp_path, json.dumps(m))) == m


@pytest.mark.parametrize("text, words", [
    ("{not json", "not valid JSON"),
    ("[]", "JSON object"),
    ('{"chest": ["a", "b"]}', "'chest'"),
    ('{"chest": ["a", "b", 3]}', "'chest'"),
])
def test_bad_maps_name_the_problem(tmp_path, text, words):
    with pytest.raises(RbmInputError, match=words):
        load_cluster_map(write(tmp_path, text))


def test_missing_file(tmp_path):
    with pytest.raises(RbmInputError, match="cannot open"):
        load_cluster_map(tmp_path / "nope.json")
