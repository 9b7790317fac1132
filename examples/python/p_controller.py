"""A P position controller in Python, as the rig's controller (`launch/python-controller.toml`).

Everything it needs comes from the rig file `eha up` hands it: the tick (`rig.ts`), the gain
(`controller.p_gain`, A/m) and the reference, which must be a plain sine. It logs its
reference and error (`telemetry.x_d`, `telemetry.e`) and a channel of its own, the running
peak of |e| (`telemetry.peak_error`).
"""

import math

import eha_rig


class P(eha_rig.Controller):
    channels = [("peak_error", "m")]

    def __init__(self, rig):
        r = rig["reference"]
        if r["kind"] != "sine" or r.get("offset", 0) or r.get("phase", 0) or r.get("ramp", 0):
            raise ValueError("p_controller.py follows a plain sine: reference.kind = \"sine\", "
                             "no offset, phase or ramp")
        self.ts = rig["rig"]["ts"]
        self.gain = rig["controller"]["p_gain"]
        self.amplitude, self.frequency = r["amplitude"], r["frequency"]
        self.peak = 0.0

    def step(self, s):
        x_d = self.amplitude * math.sin(2 * math.pi * self.frequency * s.seq * self.ts)
        e = s.x - x_d
        self.peak = max(self.peak, abs(e))
        self.telemetry.x_d, self.telemetry.e = x_d, e
        self.values[0] = self.peak
        return self.gain * (x_d - s.x)


if __name__ == "__main__":
    eha_rig.main(P)
