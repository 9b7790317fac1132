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

import iceoryx2 as iox

from . import layout, messages
from .messages import CommandSample, SensorSample

# The iceoryx2 prefix of a rig (the tests give each their own), as `eha` reads it.
PREFIX_ENV = "EHA_IOX2_PREFIX"
# The line `eha up` waits for before it starts the next stage.
READY = "eha-ready controller"


class Controller:
    """A controller: override `step`.

    `step(sensor)` gets an `eha_rig.messages.SensorSample` (SI units: x in m, pressures in
    Pa) and returns the valve current in A, or a `CommandSample`. While the station is
    tripped, `sensor.flags` has the SAFE bit (`SAFE`): the valve is not the controller's,
    and a controller should follow the actuator so that it takes over without a jump after
    `eha reset`.
    """

    SAFE = messages.SENSOR_SAFE

    def step(self, sensor):
        raise NotImplementedError("a Controller implements step(sensor) -> current in A")


def _config():
    config = iox.config.default()
    prefix = os.environ.get(PREFIX_ENV)
    if prefix:
        config.global_cfg.prefix = iox.FileName.new(prefix)
    return config


def _verifier(cls):
    return iox.AttributeVerifier.new().require(
        iox.AttributeKey.new(messages.LAYOUT_KEY), iox.AttributeValue.new(cls.LAYOUT))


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


def _sensor_board(node, service):
    """The `sensor` blackboard, opened, or created by whichever side comes first (the
    controller starts before the station), with the layout attribute either way."""
    key = iox.AttributeKey.new(messages.LAYOUT_KEY)
    value = iox.AttributeValue.new(SensorSample.LAYOUT)
    last = None
    for _ in range(1000):
        try:
            return (node.service_builder(service).blackboard_opener(ctypes.c_uint64)
                    .max_readers(messages.MAX_SUBSCRIBERS).max_nodes(messages.MAX_NODES)
                    .open_with_attributes(_verifier(SensorSample)))
        except Exception as e:
            if "DoesNotExist" not in str(e) and "IsMarkedForDestruction" not in str(e):
                raise
        try:
            return (node.service_builder(service).blackboard_creator(ctypes.c_uint64)
                    .max_readers(messages.MAX_SUBSCRIBERS).max_nodes(messages.MAX_NODES)
                    .add(ctypes.c_uint64(messages.NEWEST), SensorSample())
                    .create_with_attributes(iox.AttributeSpecifier.new().define(key, value)))
        except Exception as e:
            last = e
            if "AlreadyExists" not in str(e) and "IsBeingCreated" not in str(e):
                raise
        time.sleep(0.001)
    raise last


def run(controller, rig_id="default", announce=True):
    """Runs `controller` as rig `rig_id`'s controller until SIGINT or SIGTERM."""
    layout.check()
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    config = _config()
    lock = _hold_controller_part(config, rig_id)
    node = (iox.NodeBuilder.new().config(config)
            .signal_handling_mode(iox.SignalHandlingMode.Disabled)
            .create(iox.ServiceType.Ipc))
    name = lambda topic: iox.ServiceName.new(messages.service_name(rig_id, topic))
    try:
        board = _sensor_board(node, name(SensorSample.TOPIC))
        queue = (node.service_builder(name(CommandSample.TOPIC))
                 .publish_subscribe(CommandSample)
                 .max_publishers(messages.MAX_PUBLISHERS)
                 .max_subscribers(messages.MAX_SUBSCRIBERS)
                 .max_nodes(messages.MAX_NODES).history_size(0)
                 .subscriber_max_buffer_size(16384).subscriber_max_borrowed_samples(2)
                 .enable_safe_overflow(False)
                 .open_or_create_with_attributes(_verifier(CommandSample)))
    except Exception as e:
        raise SystemExit(f"rig {rig_id}: {e} (is its station running, with the layouts "
                         f"{SensorSample.LAYOUT!r} and {CommandSample.LAYOUT!r}?)")
    entry = board.reader_builder().create().entry(ctypes.c_uint64(messages.NEWEST), SensorSample)
    publisher = queue.publisher_builder().create()
    if announce:
        print(READY, flush=True)
    # The board's value when we came is not a sample to answer (the station publishes the
    # first only once a controller is there): a new one is a newer generation.
    seen = entry.get()
    answered = 0
    while not stop:
        if entry.is_up_to_date(seen):
            time.sleep(0)
            continue
        seen = entry.get()
        s = seen.decode_as(SensorSample)
        out = controller.step(s)
        command = out if isinstance(out, CommandSample) else CommandSample(seq=s.seq, i_v=float(out))
        command.seq = s.seq
        publisher.send_copy(command)
        answered += 1
    lock.close()
    return answered


def main(make):
    """The main of a controller script started by `eha up` (`law = "external"`), which hands
    it the run's rig file (with every key resolved) and `--out DIR` [`--lockstep`]:
    `make(rig)` builds the controller from the rig file as a dict, then `run` runs it on that
    rig's id (`--rig-id ID` overrides it). A rig file that cannot be read, or a `make` that
    raises ValueError, ends the process with one line and exit code 2."""
    import tomllib

    args = sys.argv[1:]
    path = args[0] if args and not args[0].startswith("--") else None
    if path is None:
        sys.exit("usage: CONTROLLER RIG.toml [--rig-id ID] [--out DIR] [--lockstep]")
    try:
        with open(path, "rb") as f:
            rig = tomllib.load(f)
        controller = make(rig)
    except (OSError, tomllib.TOMLDecodeError, ValueError, KeyError) as e:
        print(f"{path}: {e}", file=sys.stderr)
        sys.exit(2)
    rig_id = rig.get("rig", {}).get("id", "default")
    if "--rig-id" in args:
        rig_id = args[args.index("--rig-id") + 1]
    run(controller, rig_id=rig_id)
