"""Watch a running rig from Python: once a second, the ticks it read, the tracking error and the
valve current, from the same blocks the recorder logs (`eha_rig.live`).

    target/eha-venv/bin/python examples/python/live_reader.py --rig-id default --seconds 10

In a notebook, the same `Live(...).read()` gives numpy arrays to plot beside the rig.
"""

import argparse
import os
import time

# Before numpy and iceoryx2 load: starting them takes a core for a moment, which the rig's
# loop must not lose (eha_rig.live says why).
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))

import numpy as np  # noqa: E402

from eha_rig.live import Live  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rig-id", default="default")
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args()
    with Live(rig_id=args.rig_id, topics=("sensor", "telemetry")) as live:
        # From the moment it reads: at idle priority on a busy machine, opening can take a while.
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            time.sleep(min(1.0, max(0.0, end - time.monotonic())))
            got = {"sensor": [], "telemetry": []}
            for topic, rows in live.read():
                got[topic].append(rows)
            if not got["telemetry"]:
                print("no telemetry yet", flush=True)
                continue
            tel = np.concatenate(got["telemetry"])
            print(f"ticks {tel['seq'][0]}-{tel['seq'][-1]}: "
                  f"sensor rows {sum(map(len, got['sensor']))}, telemetry rows {len(tel)}, "
                  f"rms e {np.sqrt(np.mean(tel['e'] ** 2)):.3e} m, "
                  f"peak |i_v| {np.max(np.abs(tel['i_v'])):.3e} A, missed {live.missed}",
                  flush=True)


if __name__ == "__main__":
    main()
