"""How long a test allows for tools/vcan-vm beyond its own VM's run.

tools/vcan-vm runs one VM at a time on the machine: a boot may first wait for another suite's
VM, which holds the lock at most for its own --timeout. The longest a test gives a VM is the
VM job's (tests/test_vcan_two_process.py), so every limit a test puts on a VM adds
VM_LOCK_WAIT_S: two `make test-full` at once (four VM boots) failed a 260 s limit that did
not allow for the wait.
"""

from __future__ import annotations

JOB_TIMEOUT_S = 3600  # the VM job's --timeout: the longest any test gives a VM
VM_LOCK_WAIT_S = JOB_TIMEOUT_S  # the longest another suite's VM may hold the lock
