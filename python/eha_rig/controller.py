"""Your own controller in Python, as the rig's controller process.

A controller is a class with one `step` per sensor sample::

    from eha_rig import Controller, run

    class P(Controller):
        def __init__(self, gain):
            self.gain = gain

        def step(self, s):
            return -self.gain * s.x        # the valve current, A

    run(P(2.0), rig_id="default")

`run` opens the rig's services (`eha/<rig-id>/sensor`, a blackboard of the newest sample, and
`eha/<rig-id>/command`) with the layouts of `eha_rig.messages`, required as the Rust side
requires them, holds the rig's controller part (the station then sees this process exit and
trips at once), answers every sample (every tick in lockstep, the newest in real time) and
stops on SIGINT or SIGTERM.
"""

import ctypes
import fcntl
import os
import signal
import sys
import time

from . import bus, layout, messages
from .messages import (ChannelBlock, ChannelNames, CommandSample, SensorSample, TelemetryBlock,
                       TelemetrySample)

# The line `eha up` waits for before it starts the next stage.
READY = "eha-ready controller"


class Controller:
    """A controller: override `step`.

    `step(sensor)` gets an `eha_rig.messages.SensorSample` (SI units: x in m, pressures in
    Pa) and returns the valve current in A, or a `CommandSample`. While the station is
    tripped, `sensor.flags` has the SAFE bit (`SAFE`): the valve is not the controller's,
    and a controller should follow the actuator so that it takes over without a jump after
    `eha reset`.

    Telemetry: in `step`, set what applies of `self.telemetry` (a `TelemetrySample`: `x_d`,
    `e`, ...; the log's `telemetry.*` columns; `seq` and `i_v` are set for you), and declare
    channels of your own in `channels`, `(name, unit)` pairs (at most 16, names
    `[a-z_][a-z0-9_]*`, not a field of TelemetrySample): set `self.values[k]` for channel k in
    `step`, and the log has it as `telemetry.<name>`, the viewer as a series.
    """

    SAFE = messages.SENSOR_SAFE
    channels = ()

    def step(self, sensor):
        raise NotImplementedError("a Controller implements step(sensor) -> current in A")


def _hold_controller_part(config, rig_id):
    """The rig's controller lock, as `eha_bus::hold` takes it: an exclusive flock on
    `<root><prefix>eha-<rig-id>.controller.lock` with this process's pid in it."""
    root = config.global_cfg.root_path.to_string()
    prefix = config.global_cfg.prefix.to_string()
    os.makedirs(root, mode=0o750, exist_ok=True)
    path = os.path.join(root, f"{prefix}eha-{rig_id}.controller.lock")
    f = open(path, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "a process that is starting"
        raise SystemExit(f"rig {rig_id}: its controller part is taken (pid {holder})")
    f.truncate(0)
    f.write(str(os.getpid()))
    f.flush()
    return f


def declaration(channels):
    """A `ChannelNames` of `(name, unit)` pairs, checked as the Rust side checks them;
    ValueError says why one is refused."""
    builtin = {name for name, _ in messages.TelemetrySample._fields_}
    seen = set()
    if len(channels) > messages.CHANNELS:
        raise ValueError(f"{len(channels)} channels declared: at most {messages.CHANNELS}")
    for name, unit in channels:
        word = (name and len(name.encode()) <= messages.CHANNEL_NAME
                and all(c == "_" or "a" <= c <= "z" or (k > 0 and c.isdigit() and c.isascii())
                        for k, c in enumerate(name)))
        if not word:
            raise ValueError(f"channel name {name!r}: not [a-z_][a-z0-9_]* of at most "
                             f"{messages.CHANNEL_NAME} bytes")
        if name in builtin:
            raise ValueError(f"channel name {name!r}: telemetry.{name} is a column of the "
                             "built-in telemetry")
        if name in seen:
            raise ValueError(f"channel name {name!r} is declared twice")
        seen.add(name)
        if len(unit.encode()) > messages.CHANNEL_UNIT or any(ord(c) < 32 for c in unit):
            raise ValueError(f"channel {name}: unit {unit!r} is over {messages.CHANNEL_UNIT} "
                             "bytes or has a control character")
    text = "".join(f"{n}\t{u}\n" for n, u in channels).encode()
    names = messages.ChannelNames(seq=time.time_ns(), count=len(channels), len=len(text))
    ctypes.memmove(names.text, text, len(text))
    return names


class _Newest:
    """The newest sample on a blackboard entry, copied once into a fresh SensorSample. The
    bindings' own `get()`/`decode_as()` copy it twice and their `send_copy()` checks its type
    on every call: together a third of a Python controller's tick, so the loop calls the
    methods underneath them (with the public ones where a binding lacks them)."""

    def __init__(self, entry):
        self._get = getattr(entry, "__get", None)
        self._current = getattr(entry, "__is_up_to_date", None)
        if self._get is None or self._current is None:
            self._get = lambda: (entry, entry.get())
            self._current = lambda seen: entry.is_up_to_date(seen[1])
        # The board's value when we came is not a sample to answer (the station publishes
        # the first only once a controller is there): a new one is a newer generation.
        self._seen = self._get()[1]

    def is_new(self):
        return not self._current(self._seen)

    def take(self):
        """The newest sample. A copy the writer overwrote while it was taken is taken again."""
        while True:
            where, generation = self._get()
            s = SensorSample()
            if isinstance(where, int):
                ctypes.memmove(ctypes.addressof(s), where, ctypes.sizeof(s))
            else:
                s = generation.decode_as(SensorSample)
            if self._current(generation):
                self._seen = generation
                return s


def _sender(publisher):
    """`publisher.send_copy`, without its per-call type checks where the binding allows."""
    loan = getattr(publisher, "__loan_uninit", None)
    if loan is None:
        return publisher.send_copy

    def send(payload):
        sample = loan()
        ctypes.memmove(sample.payload_ptr, ctypes.byref(payload), ctypes.sizeof(payload))
        getattr(sample, "__assume_init")().send()

    return send


class _Ports:
    """The controller's ports on rig `rig_id`: the sensor board, the command queue, and for
    the log's readers the telemetry blocks and, with channels of its own, their declaration
    and blocks."""

    def __init__(self, node, config, rig_id, lockstep, names):
        name = lambda topic: bus.service(rig_id, topic)
        self.board = bus.board(node, config, name(SensorSample.TOPIC), SensorSample)
        self.sensor = _Newest(self.board.reader_builder().create().entry(
            ctypes.c_uint64(messages.NEWEST), SensorSample))
        # The station reads every command; lossless in both modes, as the Rust controller's.
        self.commands, self.command = bus.publisher(
            node, config, name(CommandSample.TOPIC), CommandSample, True)
        self.telemetry_queue, self.telemetry = bus.publisher(
            node, config, name(TelemetryBlock.TOPIC), TelemetryBlock, lockstep)
        self.channels = None
        if names.count:
            self.names_board = bus.board(node, config, name(ChannelNames.TOPIC), ChannelNames)
            self.names_writer = self.names_board.writer_builder().create()
            self.names_writer.entry(ctypes.c_uint64(messages.NEWEST), ChannelNames) \
                .update_with_copy(names)
            self.channels_queue, self.channels = bus.publisher(
                node, config, name(ChannelBlock.TOPIC), ChannelBlock, lockstep)


def run(controller, rig_id="default", announce=True, lockstep=False):
    """Runs `controller` as rig `rig_id`'s controller until SIGINT or SIGTERM; returns how
    many samples it answered."""
    layout.check()
    names = declaration(controller.channels)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    config = bus.config()
    lock = _hold_controller_part(config, rig_id)
    node = bus.node(config)
    try:
        ports = _Ports(node, config, rig_id, lockstep, names)
    except bus.LayoutMismatch as e:
        raise SystemExit(f"rig {rig_id}: {e}")
    except Exception as e:
        raise SystemExit(f"rig {rig_id}: {e} (is its station running, with the layouts "
                         f"{SensorSample.LAYOUT!r} and {CommandSample.LAYOUT!r}?)")
    if announce:
        print(READY, flush=True)
    answered = _loop(controller, ports, names.count, stop)
    lock.close()
    return answered


def _loop(controller, ports, count, stop):
    """Answers every new sample until `stop`; the telemetry and channels go out in blocks."""
    controller.telemetry = telemetry = TelemetrySample()
    controller.values = values = (ctypes.c_double * messages.CHANNELS)()
    tel_block, ch_block = TelemetryBlock(), ChannelBlock()
    rows, channel_bytes = 0, 8 * count
    sensor, send = ports.sensor, _sender(ports.command)
    is_new, take = sensor.is_new, sensor.take
    clock = time.perf_counter_ns
    command = CommandSample()
    answered = idle_since = 0
    while not stop:
        if not is_new():
            # Busy-poll (a sample comes within µs in lockstep), and after 20 µs let a stage
            # that shares this core run; time.sleep(0) would sleep a timer slack (~60 µs).
            now = clock()
            if not idle_since:
                idle_since = now
            elif now - idle_since > 20_000:
                os.sched_yield()
            continue
        idle_since = 0
        s = take()
        t0 = clock()
        out = controller.step(s)
        t1 = clock()
        if not isinstance(out, CommandSample):
            command.i_v = out
            out = command
        out.seq = s.seq
        send(out)
        telemetry.seq, telemetry.i_v, telemetry.compute_ns = s.seq, out.i_v, t1 - t0
        tel_block.rows[rows] = telemetry
        if count:
            row = ch_block.rows[rows]
            row.seq = s.seq
            ctypes.memmove(ctypes.addressof(row) + 8, values, channel_bytes)
        rows += 1
        answered += 1
        if rows == messages.BLOCK:
            _flush(ports, tel_block, ch_block, rows)
            rows = 0
    _flush(ports, tel_block, ch_block, rows)
    return answered


def _flush(ports, tel_block, ch_block, rows):
    if not rows:
        return
    tel_block.len = rows
    ports.telemetry.send_copy(tel_block)
    if ports.channels is not None:
        ch_block.len = rows
        ports.channels.send_copy(ch_block)


def main(make):
    """The main of a controller script started by `eha up` (`law = "external"`), which hands
    it the run's rig file (with every key resolved) and `--out DIR` [`--lockstep`]:
    `make(rig)` builds the controller from the rig file as a dict, then `run` runs it on that
    rig's id (`--rig-id ID` overrides it). A rig file that cannot be read, or a `make` that
    raises ValueError (or a controller whose channels are refused), ends the process with one
    line and exit code 2."""
    import tomllib

    args = sys.argv[1:]
    path = args[0] if args and not args[0].startswith("--") else None
    if path is None:
        sys.exit("usage: CONTROLLER RIG.toml [--rig-id ID] [--out DIR] [--lockstep]")
    try:
        with open(path, "rb") as f:
            rig = tomllib.load(f)
        controller = make(rig)
        declaration(controller.channels)
    except (OSError, tomllib.TOMLDecodeError, ValueError, KeyError) as e:
        print(f"{path}: {e}", file=sys.stderr)
        sys.exit(2)
    rig_id = rig.get("rig", {}).get("id", "default")
    if "--rig-id" in args:
        rig_id = args[args.index("--rig-id") + 1]
    run(controller, rig_id=rig_id, lockstep="--lockstep" in args)
