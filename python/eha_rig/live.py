"""A running rig's log, live, as numpy arrays: for a notebook or a script beside the rig.

    from eha_rig.live import Live

    with Live(rig_id="default", topics=("sensor", "telemetry")) as live:
        for topic, rows in live.blocks():
            print(topic, rows["seq"][-1], rows["x"].mean() if topic == "sensor" else "")

It reads the blocks the recorder reads (`<topic>/block`: up to 64 consecutive samples), as a
best-effort reader: it never slows the loop, not even in lockstep, and when it falls behind it
loses blocks, which `Live.missed` counts. Each block comes as a numpy structured array with the
message's fields (`rows["x"]`, `rows["p_t"]`, ...; `docs/messages.md` has them with their
units); the controller's own channels come with their declared names instead of `c0`, `c1`.

A reader must not take a core from the loop either: on a machine with few cores a busy Python
process held the controller up for milliseconds at a time, and the station tripped on the
oscillation the missed commands set off. So `Live` moves its process to SCHED_IDLE (it runs
only when nothing else wants a core), as the rig's own viewer does; `idle=False` keeps it.
"""

import ctypes
import os
import sys
import time

import numpy as np

from . import bus, layout, messages

BLOCKS = {cls.ROW.TOPIC: cls for cls in messages.BLOCKS
          if cls.ROW.TOPIC in ("sensor", "command", "telemetry", "channels", "truth")}


_NUMPY = {"u64": "<u8", "u32": "<u4", "f64": "<f8"}


def dtype(cls):
    """The numpy dtype of message `cls`: its fields, kinds and offsets as the Rust side has
    them."""
    names = [name for name, _ in cls._fields_]
    return np.dtype({"names": names,
                     "formats": [_NUMPY[cls.KINDS[n]] for n in names],
                     "offsets": [getattr(cls, n).offset for n in names],
                     "itemsize": ctypes.sizeof(cls)})


def idle_priority():
    """Moves this process to SCHED_IDLE, where it runs only on a core nobody else wants."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError) as e:
        print(f"eha_rig.live: SCHED_IDLE refused ({e}); reading at normal priority",
              file=sys.stderr)


class Live:
    """Best-effort readers of a running rig's blocks of `topics` (of BLOCKS)."""

    def __init__(self, rig_id="default", topics=("sensor", "telemetry"), buffer=256, idle=True):
        if idle:
            idle_priority()
        unknown = [t for t in topics if t not in BLOCKS]
        if unknown:
            raise ValueError(f"no such topic: {', '.join(unknown)} (have {', '.join(BLOCKS)})")
        layout.check()
        self.rig_id = rig_id
        self._config = bus.config()
        self._node = bus.node(self._config)
        self._ports = {}
        for topic in topics:
            cls = BLOCKS[topic]
            queue, port = bus.subscriber(self._node, self._config,
                                         bus.service(rig_id, cls.TOPIC), cls, buffer)
            self._ports[topic] = (cls, queue, port)
        self._last = {}
        self._names = None
        #: Samples lost per topic: ticks between two blocks that no block held.
        self.missed = {topic: 0 for topic in topics}

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

    def close(self):
        self._ports.clear()

    def read(self):
        """Every block queued now, oldest first, as (topic, rows) pairs."""
        out = []
        for topic, (cls, _, port) in self._ports.items():
            while True:
                sample = port.receive()
                if sample is None:
                    break
                rows = self._rows(topic, cls, sample)
                sample.delete()
                if len(rows):
                    self._count_missed(topic, rows)
                    out.append((topic, rows))
        return out

    def blocks(self, poll=0.05, stop=None):
        """Yields (topic, rows) as blocks come, until `stop()` is true (or forever)."""
        while stop is None or not stop():
            got = self.read()
            yield from got
            if not got:
                time.sleep(poll)

    def channel_names(self):
        """The controller's own channels, (name, unit) pairs as it declared them."""
        board = bus.board(self._node, self._config,
                          bus.service(self.rig_id, messages.ChannelNames.TOPIC),
                          messages.ChannelNames)
        entry = board.reader_builder().create().entry(
            ctypes.c_uint64(messages.NEWEST), messages.ChannelNames)
        names = entry.get().decode_as(messages.ChannelNames)
        text = bytes(names.text[:names.len]).decode()
        return [tuple((line.split("\t") + [""])[:2]) for line in text.splitlines()]

    def _rows(self, topic, cls, sample):
        block = cls.from_address(sample.payload_ptr)
        n = min(int(block.len), messages.BLOCK)
        size = ctypes.sizeof(cls.ROW)
        rows_at = sample.payload_ptr + cls.rows.offset
        raw = (ctypes.c_char * (n * size)).from_address(rows_at)
        rows = np.frombuffer(raw, dtype(cls.ROW), count=n).copy()
        if topic == "channels":
            if self._names is None:
                self._names = [name for name, _ in self.channel_names()]
            names = list(rows.dtype.names)
            names[1:1 + len(self._names)] = self._names
            rows.dtype.names = names
        return rows

    def _count_missed(self, topic, rows):
        first, last = int(rows["seq"][0]), int(rows["seq"][-1])
        before = self._last.get(topic)
        if before is not None and first > before + 1:
            self.missed[topic] += first - before - 1
        self._last[topic] = last
