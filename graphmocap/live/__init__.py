"""Live tracking over Lab Streaming Layer (LSL): ``graphmocap replay`` and ``graphmocap live``.

* :mod:`graphmocap.live.layout` — the source stream's sample layout (pure numpy);
* :mod:`graphmocap.live.lsl` — stream descriptions, resolving, the machine-scope LSL config;
* :mod:`graphmocap.live.replay` — play a take out as a source stream at its real timing;
* :mod:`graphmocap.live.decode` — one sample → every body's planes (vectorised), packed for a worker;
* :mod:`graphmocap.live.shards` — the trackers: in this process, or bodies sharded over worker processes;
* :mod:`graphmocap.live.writer` — the pose streams and the appending result folder;
* :mod:`graphmocap.live.session` — the live loop: resolve, decode, track, publish, faults, finish.

pylsl is imported only when a stream is made or resolved.
"""
