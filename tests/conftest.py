"""Test-session settings shared by every test module."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

from graphmocap.live.lsl import private_config

# Lab Streaming Layer: discovery restricted to this machine (loopback only), on ports of this test
# session (a copy of configs/lsl/lsl_api.cfg) so that concurrent sessions on one machine neither see
# nor crowd out each other's streams. liblsl reads the file named by LSLAPICFG when pylsl is first
# used, so this is set before any test imports pylsl; the live tests pass it to every subprocess.
_folder = tempfile.mkdtemp(prefix="graphmocap-lsl-")
atexit.register(shutil.rmtree, _folder, True)
os.environ["LSLAPICFG"] = str(private_config(_folder, 20000 + 100 * (os.getpid() % 100)))
