"""The object dictionary of an EDS file, parsed once per process.

canopen.import_od parses the whole file (configparser, then ~190 objects) for every node:
a run builds 17 (8 remote nodes in the master, 8 local ones in the simulator, one for the
rated torque), 5-7 ms each on this machine, for the same file every time. The file is
parsed once (without a node ID) and kept pickled; each call returns a new dictionary,
unpickled (about 1 ms), with its node ID applied: every value written `$NODEID+...` in the
file is resolved as canopen resolves it (tests/test_eds.py compares every entry with a
fresh canopen parse for each node ID). A node that changes its dictionary never changes
another's. The file's size and modification time are part of the key, so an edited file is
parsed again.
"""

from __future__ import annotations

import os
import pickle
import re
import threading

import canopen
from canopen.objectdictionary import datatypes

_lock = threading.Lock()
_parsed: dict[tuple, tuple[bytes, bool]] = {}
# Values canopen keeps as written (it substitutes $NODEID in integer values only).
_AS_WRITTEN = {
    datatypes.OCTET_STRING,
    datatypes.DOMAIN,
    datatypes.VISIBLE_STRING,
    datatypes.UNICODE_STRING,
    *datatypes.FLOAT_TYPES,
}


def load_od(
    eds_path: str | os.PathLike[str], node_id: int | None = None
) -> canopen.ObjectDictionary:
    """canopen.import_od(eds_path, node_id), a new object each call, parsed once."""
    path = os.path.realpath(eds_path)
    st = os.stat(path)
    key = (path, st.st_size, st.st_mtime_ns)
    with _lock:
        entry = _parsed.get(key)
    if entry is None:
        od = canopen.import_od(path, None)
        # canopen records the node ID in the dictionary only if the file has this section.
        with open(path, encoding="utf-8", errors="replace") as f:
            commissioning = "[devicecomissioning]" in f.read().lower()
        entry = (pickle.dumps(od, protocol=pickle.HIGHEST_PROTOCOL), commissioning)
        with _lock:
            _parsed[key] = entry
    blob, commissioning = entry
    od = pickle.loads(blob)  # noqa: S301 - our own bytes, made above in this process
    if node_id is not None:
        _apply_node_id(od, node_id, commissioning)
    return od


def _apply_node_id(od: canopen.ObjectDictionary, node_id: int, commissioning: bool) -> None:
    """What import_od(path, node_id) does with the node ID, on a dictionary parsed without."""
    if commissioning:
        od.node_id = node_id
    for obj in od.values():
        for var in obj.values() if hasattr(obj, "values") else (obj,):
            if var.data_type in _AS_WRITTEN:
                continue
            for raw, attr in (("default_raw", "default"), ("value_raw", "value")):
                text = getattr(var, raw, None)
                if text is None:
                    continue
                text = text.replace(" ", "").upper()
                if "$NODEID" in text:
                    setattr(var, attr, int(re.sub(r"\+?\$NODEID\+?", "", text), 0) + node_id)
