"""Test-session settings shared by every test module."""

from __future__ import annotations

import os
from pathlib import Path

# Lab Streaming Layer: discovery restricted to this machine (loopback only). liblsl reads the file named
# by LSLAPICFG when pylsl is first used, so this must be set before any test imports pylsl; the live
# tests pass the same environment to every subprocess.
os.environ["LSLAPICFG"] = str(Path(__file__).resolve().parents[1] / "configs" / "lsl" / "lsl_api.cfg")
