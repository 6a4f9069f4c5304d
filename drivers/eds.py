"""The object dictionary of an EDS file, parsed once per process and node ID.

canopen.import_od parses the whole file (configparser, then ~190 objects) for every node:
a run builds 17 (8 remote nodes in the master, 8 local ones in the simulator, one for the
rated torque), 5-7 ms each on this machine, 0.1 s of every drive's start-up, for the same
file every time. The parsed dictionary is kept pickled, and each call returns a new one,
unpickled (about 1 ms): a node that changes its dictionary never changes another's. The
file's size and modification time are part of the key, so an edited file is parsed again.
"""

from __future__ import annotations

import os
import pickle
import threading

import canopen

_lock = threading.Lock()
_parsed: dict[tuple, bytes] = {}


def load_od(
    eds_path: str | os.PathLike[str], node_id: int | None = None
) -> canopen.ObjectDictionary:
    """canopen.import_od(eds_path, node_id), a new object each call, parsed once."""
    path = os.path.realpath(eds_path)
    st = os.stat(path)
    key = (path, st.st_size, st.st_mtime_ns, node_id)
    with _lock:
        blob = _parsed.get(key)
    if blob is None:
        od = canopen.import_od(path, node_id)
        blob = pickle.dumps(od, protocol=pickle.HIGHEST_PROTOCOL)
        with _lock:
            _parsed[key] = blob
        return od
    return pickle.loads(blob)  # noqa: S301 - our own bytes, made just above in this process
