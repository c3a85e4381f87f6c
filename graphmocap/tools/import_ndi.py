"""Import an NDI raw file as a readings take (the library call behind ``graphmocap import ndi``).

Mapping: subitem ``s`` of the raw file (a sensor) is the camera with ID ``s`` in the rig; item ``i`` (a
marker) is marker ID ``i + 1`` (NDI numbers markers from 1). Frame ``k`` is at ``k / frequency``. Missing
readings (below −1e28) are no rows; readings of markers that no body in ``bodies`` carries are counted and
left out (a take only holds markers of its bodies), and so are those of sensors the rig does not have —
both counts are in the result and in ``take.yaml``'s ``meta.ndi``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphmocap.core.model import Observations, Take
from graphmocap.core.readings import planes_from_readings
from graphmocap.io.ndi import ndi_missing, read_ndi
from graphmocap.io.schema import read_bodies, read_rig
from graphmocap.io.take_io import write_take

__all__ = ["NdiImport", "import_ndi", "ndi_readings_take"]


@dataclass(frozen=True)
class NdiImport:
    """What :func:`import_ndi` wrote: the take folder, its counts, and the readings left out."""

    out: Path
    frames: int
    rate_hz: float
    readings: int
    missing: int
    unknown_marker: int
    unknown_sensor: int

    def lines(self) -> list[str]:
        return [
            f"wrote {self.out}: {self.frames} frames at {self.rate_hz:g} Hz, {self.readings} readings",
            f"  missing values: {self.missing}; left out: {self.unknown_marker} of markers on no body, "
            f"{self.unknown_sensor} of sensors not in the rig",
        ]


def ndi_readings_take(raw_path: str | Path, rig, nominal: dict, bodies: tuple) -> tuple[Take, np.ndarray, dict]:
    """The readings take of an NDI raw file (see the module docstring); returns ``(take, readings, counts)``."""
    f = read_ndi(raw_path)
    data = f.data  # (F, markers, sensors)
    present = ~ndi_missing(data)
    frame, item, sensor = np.nonzero(present)  # frame-major, then marker, then sensor
    u = data[frame, item, sensor].astype(float)
    marker = item.astype(np.int64) + 1
    known_m = np.concatenate([b.marker_ids for b in bodies])
    ok_m = np.isin(marker, known_m)
    ok_s = np.isin(sensor, rig.ids)
    keep = ok_m & ok_s
    counts = {
        "missing": int((~present).sum()),
        "unknown_marker": int((~ok_m).sum()),
        "unknown_sensor": int((ok_m & ~ok_s).sum()),
    }
    frame, marker, cam, u = frame[keep].astype(np.int64), marker[keep], sensor[keep].astype(np.int64), u[keep]
    rate = float(f.frequency_hz)
    time = frame / rate  # t_k = k / frequency
    n, d, sig = planes_from_readings(rig, cam, u, nominal)
    obs = Observations(frame, time, cam, marker, n, d, sig, u)
    meta = {"ndi": {"source": Path(raw_path).name, "comment": f.comment(), **counts}}
    take = Take(rate, f.n_frames, 0.0, tuple(bodies), obs, rig, {}, meta)
    return take, u, counts


def import_ndi(raw: str | Path, rig: str | Path, bodies: str | Path | None, out: str | Path) -> NdiImport:
    """Convert the NDI raw file ``raw`` into a readings take folder ``out``.

    Parameters
    ----------
    raw : NDI raw file (items = markers, subitems = sensors)
    rig : rig.yaml whose camera IDs are the sensor numbers 0, 1, ... (any camera kind)
    bodies : bodies.yaml giving the markers' body coordinates (required: a take's bodies carry them and an
        NDI raw file has none; ``None`` is an error saying so)
    out : take folder to write

    Raises
    ------
    TakeFormatError
        A malformed NDI file (``file: header: …`` / ``file: frame K: …``) or YAML file.
    ValueError
        No ``bodies``.
    """
    if bodies is None:
        raise ValueError(
            "import ndi: --bodies B.yaml is needed: a take's bodies.yaml gives each marker's body coordinates, "
            "and an NDI raw file carries none"
        )
    rig_obj, nominal = read_rig(rig, display=str(rig))
    body_objs = read_bodies(bodies, display=str(bodies))
    take, u, counts = ndi_readings_take(raw, rig_obj, nominal, body_objs)
    folder = write_take(take, out, readings=u, nominal_range_m=nominal)
    return NdiImport(folder, take.n_frames, take.rate_hz, len(u), **counts)
