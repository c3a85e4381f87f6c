"""The pylsl side of graphmocap's streams: stream descriptions, resolving, the machine-scope config file.

pylsl reads its configuration (``lsl_api.cfg``, or the file named by the ``LSLAPICFG`` environment
variable) when it is first used. :data:`MACHINE_SCOPE_CONFIG` is a copy shipped with graphmocap that
keeps discovery on this machine (``ResolveScope = machine``, loopback only): point ``LSLAPICFG`` at
it on a quiet network or for tests.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from graphmocap.io.configs import configs_root
from graphmocap.live.layout import SourceLayout

__all__ = [
    "MACHINE_SCOPE_CONFIG",
    "import_pylsl",
    "private_config",
    "source_info",
    "layout_of",
    "rig_yaml_of",
    "resolve",
    "SOURCE_TYPE",
    "description_children",
]

SOURCE_TYPE = "LinearCameraPlanes"


MACHINE_SCOPE_CONFIG = configs_root() / "lsl" / "lsl_api.cfg"


def private_config(folder: str | Path, base_port: int, port_range: int = 64) -> Path:
    """A copy of :data:`MACHINE_SCOPE_CONFIG` on ports of its own: ``folder/lsl_api.cfg``.

    Outlets bind ``base_port .. base_port + port_range − 1`` and resolvers ask there (and on
    ``base_port − 1``), so processes using it see only each other — a test session or a benchmark
    then neither sees nor disturbs other LSL users of the machine (liblsl's default range holds 32
    outlets; beyond that outlets get random ports that unicast discovery cannot find).
    """
    text = MACHINE_SCOPE_CONFIG.read_text(encoding="utf-8")
    ports = f"[ports]\nMulticastPort = {base_port - 1}\nBasePort = {base_port}\nPortRange = {port_range}\n"
    text = text.replace("[ports]\n", ports, 1)
    path = Path(folder) / "lsl_api.cfg"
    path.write_text(text, encoding="utf-8")
    return path


def import_pylsl() -> Any:
    """``pylsl``, or a ValueError with one readable line when it cannot be loaded."""
    try:
        import pylsl
    except (ImportError, RuntimeError, OSError) as exc:
        raise ValueError(
            f"pylsl (Lab Streaming Layer) is not usable: {exc}; install it with `pip install pylsl`"
        ) from None
    return pylsl


def source_info(layout: SourceLayout, name: str, source_id: str, rig_yaml: str | None = None) -> Any:
    """``pylsl.StreamInfo`` of a source stream with ``layout`` (channels and settings in the description)."""
    pylsl = import_pylsl()
    info = pylsl.StreamInfo(name, SOURCE_TYPE, layout.n_channels, layout.rate_hz, pylsl.cf_double64, source_id)
    desc = info.desc()
    gm = desc.append_child("graphmocap")
    for k, v in layout.to_dict().items():
        gm.append_child_value(k, v)
    if rig_yaml is not None:
        gm.append_child_value("rig_yaml", rig_yaml)
    channels = desc.append_child("channels")
    for ch in layout.channels():
        node = channels.append_child("channel")
        for k, v in ch.items():
            node.append_child_value(k, v)
    acq = desc.append_child("acquisition")
    acq.append_child_value("manufacturer", "graphmocap")
    acq.append_child_value("model", "linear-camera readings")
    return info


def description_children(node: Any) -> list[Any]:
    """The element children of a ``pylsl.XMLElement``."""
    out = []
    child = node.first_child()
    while not child.empty():
        out.append(child)
        child = child.next_sibling()
    return out


def layout_of(info: Any) -> SourceLayout:
    """The :class:`SourceLayout` of a resolved stream's full info; ValueError (one line) if it has none."""
    desc = info.desc()
    gm = desc.child("graphmocap")
    if gm.empty():
        raise ValueError(
            f"stream {info.name()!r} (type {info.type()!r}) has no graphmocap description: not a graphmocap source"
        )
    settings = {c.name(): c.child_value() for c in description_children(gm) if c.name() != "rig_yaml"}
    channels = [
        {c.name(): c.child_value() for c in description_children(ch)}
        for ch in description_children(desc.child("channels"))
    ]
    layout = SourceLayout.from_description(settings, channels)
    if layout.n_channels != info.channel_count():
        raise ValueError(
            f"stream {info.name()!r}: {info.channel_count()} channels, its description lays out {layout.n_channels}"
        )
    return layout


def rig_yaml_of(info: Any) -> str | None:
    """The rig YAML a source put into its description (``graphmocap replay`` does), or None."""
    node = info.desc().child("graphmocap").child("rig_yaml")
    return None if node.empty() else node.child_value()


def read_rig_text(text: str):
    """``read_rig`` of a rig YAML text (rig, nominal ranges)."""
    from graphmocap.io.schema import read_rig

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig.yaml"
        path.write_text(text, encoding="utf-8")
        return read_rig(path, display="rig.yaml (from the stream description)")


def rig_text(rig, nominal) -> str:
    """The YAML text :func:`graphmocap.io.take_io.write_rig` writes for ``rig``."""
    from graphmocap.io.schema import write_rig

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig.yaml"
        write_rig(rig, path, nominal)
        return path.read_text(encoding="utf-8")


def resolve(name_or_id: str, timeout: float, *, stream_type: str | None = None) -> Any | None:
    """The first stream whose ``source_id`` or ``name`` is ``name_or_id`` within ``timeout`` s, or None."""
    pylsl = import_pylsl()
    if "'" in name_or_id:
        raise ValueError(f"stream name {name_or_id!r}: quotes are not allowed")
    pred = f"(source_id='{name_or_id}' or name='{name_or_id}')"
    if stream_type is not None:
        pred += f" and type='{stream_type}'"
    # fresh one-second resolves until the timeout: a resolve started before the outlet appeared can miss it
    # for good when several processes start at once (seen with liblsl 1.16/pylsl 1.18.6, machine scope)
    t_end = time.monotonic() + max(0.0, float(timeout))
    while True:
        found = pylsl.resolve_bypred(pred, 1, max(0.05, min(1.0, t_end - time.monotonic())))
        if found:
            return found[0]
        if time.monotonic() >= t_end:
            return None


def config_warning() -> str | None:
    """A one-line note when ``LSLAPICFG`` names a missing file (liblsl would silently ignore it)."""
    path = os.environ.get("LSLAPICFG")
    if path and not Path(path).is_file():
        return f"LSLAPICFG={path} does not exist: LSL uses its default configuration"
    return None
