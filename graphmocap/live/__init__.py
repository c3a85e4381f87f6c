"""Live tracking over Lab Streaming Layer (LSL): ``graphmocap replay`` and ``graphmocap live``.

* :mod:`graphmocap.live.layout` — the source stream's sample layout (pure numpy);
* :mod:`graphmocap.live.lsl` — stream descriptions, resolving, the machine-scope LSL config;
* :mod:`graphmocap.live.replay` — play a take out as a source stream at its real timing;
* :mod:`graphmocap.live.session` — track a source frame by frame, publish poses, write the result folder.

pylsl is imported only when a stream is made or resolved.
"""
