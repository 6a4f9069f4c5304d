"""drivers/eds.py: the EDS parsed once per process, a dictionary of its own for every node."""

from __future__ import annotations

import shutil
from pathlib import Path

import canopen

from drivers.eds import load_od
from drivers.motors import DEFAULT_EDS


def _contents(od: canopen.ObjectDictionary) -> list[tuple]:
    out = [("node_id", od.node_id)]
    for index in sorted(od.keys()):
        obj = od[index]
        members = obj.values() if hasattr(obj, "values") else [obj]
        for v in members:
            out.append(
                (index, v.subindex, v.name, v.data_type, v.access_type, v.default, v.min, v.max)
                + (v.value, v.default_raw, getattr(v, "value_raw", None), v.relative)
            )
    return out


def test_every_call_gives_a_new_dictionary_equal_to_a_fresh_parse() -> None:
    """Parsed once without a node ID, each node's dictionary is what canopen would parse for
    it: every entry, the $NODEID-relative COB-IDs included, for every node ID the rig uses."""
    for node_id in (None, *range(1, 9), 127):
        a, b = load_od(DEFAULT_EDS, node_id), load_od(DEFAULT_EDS, node_id)
        assert a is not b and a[0x1018] is not b[0x1018]
        assert (
            _contents(a) == _contents(b) == _contents(canopen.import_od(str(DEFAULT_EDS), node_id))
        )
    # $NODEID is resolved per node: node 7's TPDO1 COB-ID is not node 1's.
    assert load_od(DEFAULT_EDS, 7)[0x1800][1].default != load_od(DEFAULT_EDS, 1)[0x1800][1].default


def test_an_edited_file_is_parsed_again(tmp_path: Path) -> None:
    eds = tmp_path / "drive.eds"
    shutil.copy(DEFAULT_EDS, eds)
    before = load_od(eds, 1)[0x1008].default
    eds.write_text(eds.read_text().replace(f"DefaultValue={before}", "DefaultValue=edited", 1))
    assert load_od(eds, 1)[0x1008].default == "edited"


def test_a_file_with_a_commissioning_node_id_resolves_as_canopen_does(tmp_path: Path) -> None:
    """With [DeviceComissioning] NodeID in the file, canopen uses it when no node ID is
    given and records the node ID in the dictionary: the same here, for both cases."""
    eds = tmp_path / "commissioned.eds"
    eds.write_text(DEFAULT_EDS.read_text() + "\n[DeviceComissioning]\nNodeID=5\nBaudrate=1000\n")
    for node_id in (None, 3):
        assert _contents(load_od(eds, node_id)) == _contents(canopen.import_od(str(eds), node_id))
    assert load_od(eds)[0x1800][1].default == load_od(eds, 5)[0x1800][1].default
